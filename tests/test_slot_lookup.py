"""Which component fills a slot: by name, by its model's role, else by the slot's contract."""

from __future__ import annotations

from dataclasses import replace

import pytest

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.catalogue import labview_scenario, paper_scenario
from capsule_cosim.harness.scenarios.slots import slot_component


def _renamed(scenario_name: str, old: str, new: str, model: str):
    """The scenario with component ``old`` renamed ``new`` and its FMU a user's ``model``."""
    s = paper_scenario(scenario_name) if scenario_name != "labview" else labview_scenario()
    comps = tuple(
        replace(c, name=new, source=f"resources/{model}.fmu") if c.name == old else c
        for c in s.components
    )
    return replace(s, components=comps)


def test_a_users_controller_in_an_instance_named_otherwise_fills_the_slot() -> None:
    # the LabVIEW scenario's controller slot is the instance "link"; a user's PID swapped
    # into it keeps that name, and its model is in no registry
    s = _renamed("labview", "link", "link", "PidController")
    assert slot_component(s, "controller", "x").name == "link"


def test_a_users_estimator_renamed_fills_its_slot_and_nothing_else_does() -> None:
    s = _renamed("mpc_ekf_cam1_0to30", "estimator", "fusion", "MyFilter")
    assert slot_component(s, "estimator", "x").name == "fusion"
    assert slot_component(s, "controller", "x").name == "controller"


def test_a_slot_nothing_fills_is_named() -> None:
    s = paper_scenario("mpc_cam30_0to30")
    s = replace(s, components=tuple(c for c in s.components if c.name != "controller"))
    with pytest.raises(UserError, match="no component fills slot controller"):
        slot_component(s, "controller", "x")
