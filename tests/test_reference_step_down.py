"""A reference step down from a target past the diagonal pair's reach (a timed event).

The blended pattern (1, s, 1, s) must follow the planned pitch down, as it follows it
up: switching to the new target's pattern at once drops coils 2 and 4 in one MPC step,
a torque step that rings the lightly damped pitch mode for most of the trial.
"""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from pathlib import Path

import numpy as np

from capsule_cosim.components.closed_loop import paper_config
from capsule_cosim.harness.master.manipulators import TimedEvent
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.scenarios.catalogue import scenario_from_config
from capsule_cosim.harness.ssp import load_scenario, write_sources

STEP_AT = Fraction(7)
"""The reference step, s: after the 40 deg climb has settled (5.3 s from control start)."""


def test_a_step_down_from_the_blend_keeps_the_slew_limit_and_settles(tmp_path: Path) -> None:
    cfg = paper_config("mpc_cam30", "0to30", theta_ref=math.radians(40.0))
    scenario = scenario_from_config("step_down", cfg, "40 -> 30 deg at 7 s")
    event = TimedEvent(STEP_AT, "controller.theta_ref", "set", math.radians(30.0))
    scenario = dataclasses.replace(scenario, events=(event,))
    write_sources(scenario, tmp_path / "step_down")
    loaded = load_scenario(tmp_path / "step_down", backend="inprocess")
    try:
        r = run_loaded(loaded, "inprocess", stop_time=Fraction(11))
    finally:
        loaded.cleanup()
    assert r.error is None
    t, theta = r.data["time"], np.degrees(r.data["plant.theta"])
    du_max = cfg.controller.du_max  # type: ignore[union-attr]
    for coil in ("controller.u2", "controller.u4"):
        u = r.data[coil][t >= float(STEP_AT) - 0.1]
        # coils 2 and 4 carry s times the pattern current u; s follows the planned pitch,
        # so they change by the slew of u and of s, not at once (the switch to the
        # target's pair dropped them by 0.155 A in one step)
        assert np.max(np.abs(np.diff(u))) < 2.0 * du_max, coil
    late = theta[t >= 9.5]
    assert np.all(np.abs(late - 30.0) <= 2.5), (late.min(), late.max())
