"""A run's metrics judge the reference in force at its end, from the last change of it.

A timed event on ``controller.theta_ref`` (a reference step) changes the target: the
settling time, the overshoot and the IAE are those of the response to that step, not
distances to the start value.
"""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from pathlib import Path

import pytest

from capsule_cosim.harness.master.manipulators import TimedEvent
from capsule_cosim.harness.run.session import judged_target, record_run
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import load_scenario, write_sources

NAME = "mpc_cam30_0to30"
START = math.radians(30.0)
CONTROL_START = 1.0


def _judged(tmp_path: Path, events: tuple[TimedEvent, ...], stop: Fraction | None = None):
    scenario = dataclasses.replace(paper_scenario(NAME), events=events)
    write_sources(scenario, tmp_path / NAME)
    loaded = load_scenario(tmp_path / NAME, backend="inprocess")
    try:
        return judged_target(loaded, stop)
    finally:
        loaded.cleanup()


def _set(t: float, deg: float) -> TimedEvent:
    return TimedEvent(Fraction(t), "controller.theta_ref", "set", math.radians(deg))


@pytest.mark.parametrize(
    ("events", "stop", "target_deg", "counted_from"),
    [
        ((), None, 30.0, CONTROL_START),
        ((_set(0.5, 20.0),), None, 20.0, CONTROL_START),  # before control starts
        ((_set(8.0, 20.0),), None, 20.0, 8.0),  # a step: counted from it
        ((_set(8.0, 20.0), _set(12.0, 25.0)), None, 25.0, 12.0),
        ((_set(8.0, 20.0),), Fraction(6), 30.0, CONTROL_START),  # after the stop: none
        ((_set(8.0, 30.0),), None, 30.0, CONTROL_START),  # no change: no step
    ],
    ids=["none", "before-start", "step", "two-steps", "after-stop", "same"],
)
def test_target_in_force_and_where_counts_start(
    tmp_path: Path,
    events: tuple[TimedEvent, ...],
    stop: Fraction | None,
    target_deg: float,
    counted_from: float,
) -> None:
    ref, t0 = _judged(tmp_path, events, stop)
    assert math.degrees(ref) == pytest.approx(target_deg, abs=1e-9)
    assert t0 == counted_from


def test_a_step_is_judged_by_the_response_to_it(tmp_path: Path) -> None:
    # 30 deg, then 25 deg at 8 s: the metrics are those of the step down, not the
    # distance of the whole run to 30 deg (which would never settle).
    scenario = dataclasses.replace(paper_scenario(NAME), events=(_set(8.0, 25.0),))
    write_sources(scenario, tmp_path / NAME)
    run = record_run(tmp_path / NAME, "inprocess", tmp_path / "out", Fraction(16), plot=False)
    m = run.metrics
    assert m["target_deg"] == pytest.approx(25.0)
    assert m["control_start_s"] == 8.0
    assert m["settled"] is True and 0.0 < m["settling_time_s"] < 6.0
    assert abs(m["final_theta_deg"] - 25.0) < 2.5
