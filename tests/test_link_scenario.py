"""The bridged scenario's sources: generated from the paper scenario, committed, readable."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from capsule_cosim.harness import workspace
from capsule_cosim.harness.run.overrides import apply_overrides
from capsule_cosim.harness.run.session import controller_settings
from capsule_cosim.harness.scenarios.catalogue import (
    LABVIEW_NAME,
    SCENARIO_NAMES,
    labview_scenario,
    paper_scenario,
)
from capsule_cosim.harness.ssp import load_scenario, pack, source_files, write_sources
from capsule_cosim.harness.workspace import SCENARIO_SOURCES


def test_committed_sources_equal_generated() -> None:
    """After a recalibration: ``capsule-cosim build --regenerate-sources``."""
    files = source_files(labview_scenario())
    folder = SCENARIO_SOURCES / LABVIEW_NAME
    on_disk = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
    assert on_disk == set(files)
    for member, data in files.items():
        assert (folder / member).read_bytes() == data, f"{LABVIEW_NAME}/{member} is stale"


def test_the_link_takes_the_controller_slot() -> None:
    local, bridged = paper_scenario("mpc_ekf_cam1_0to30"), labview_scenario()
    assert LABVIEW_NAME not in SCENARIO_NAMES  # not one of the paper's eight
    names = [c.name for c in bridged.components]
    assert names == [c.name if c.name != "controller" else "link" for c in local.components]
    ctl, link = local.component("controller"), bridged.component("link")
    assert link.model == "LabviewLink" and link.step == ctl.step
    assert link.parameter("rate_hz") == 1 / ctl.step
    assert link.parameter("theta_ref") == ctl.parameter("theta_ref")
    assert link.parameter("control_start_s") == ctl.parameter("control_start_s") == 1.0
    for c in local.components:
        if c.name != "controller":
            assert bridged.component(c.name) == c

    def ends(element: str, connector: str) -> tuple[str, str]:
        return ("link" if element == "controller" else element), connector

    renamed = {
        (*ends(s.start_element, s.start_connector), *ends(s.end_element, s.end_connector))
        for s in local.connections
    }
    extra = {
        (s.start_element, s.start_connector, s.end_element, s.end_connector)
        for s in bridged.connections
    }
    assert renamed < extra
    assert extra - renamed == {
        ("estimator", "bias_hat", "link", "bias_hat"),
        ("estimator", "var_theta", "link", "var_theta"),
        ("camera", "frame", "link", "frame"),
    }
    assert "link.age" in bridged.recorded and "link.u1" in bridged.recorded
    assert (bridged.base_step, bridged.stop_time) == (local.base_step, local.stop_time)


def test_a_run_takes_target_and_control_start_from_the_link(tmp_path: Path) -> None:
    """The metrics of a bridged run count from the control start of PC 2's controller."""
    write_sources(labview_scenario(), tmp_path / "lv")
    loaded = load_scenario(tmp_path / "lv", backend="inprocess")
    try:
        assert controller_settings(loaded) == (math.radians(30.0), 1.0)
        changed = apply_overrides(loaded, ["link.theta_ref=0.35", "link.control_start_s=2.5"])
        assert controller_settings(changed) == (0.35, 2.5)
    finally:
        loaded.cleanup()


@pytest.mark.slow
def test_archive_loads_with_the_link_fmu(tmp_path: Path) -> None:
    from fmpy.ssp.ssd import read_ssd

    from capsule_cosim.harness.fmu.build import build_fmus

    build_fmus(workspace.fmu_dir())
    archive = pack(SCENARIO_SOURCES / LABVIEW_NAME, tmp_path / "lv.ssp", workspace.fmu_dir())
    assert [c.name for c in read_ssd(str(archive)).system.elements][3] == "link"
    loaded = load_scenario(archive, backend="fmu")
    try:
        assert loaded.variables["link"]["port"].causality == "parameter"
        assert loaded.scenario.component("link").parameter("port") == 50100
    finally:
        loaded.cleanup()
