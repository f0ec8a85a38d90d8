"""The master on the in-process backend: reference equality, events, failures."""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.components.closed_loop import paper_config, run_closed_loop
from capsule_cosim.harness.master import TimedEvent
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import LoadedScenario, load_scenario, write_sources


def _load(name: str, tmp: Path | None = None) -> LoadedScenario:
    """The scenario generated from the current parameters (independent of the committed copy)."""
    import tempfile

    dest = Path(tempfile.mkdtemp(prefix="cosim-test-")) if tmp is None else tmp
    write_sources(paper_scenario(name), dest / name)
    return load_scenario(dest / name, backend="inprocess")


def test_multirate_master_reproduces_the_reference_loop() -> None:
    """IMU and EKF at 20 ms, MPC at the gcd of its period and the pre-actuation instants:
    bit for bit the trajectory of the 1 ms reference."""
    loaded = _load("mpc_ekf_cam1_90to30")
    steps = {c.name: c.step for c in loaded.scenario.components}
    mpc = paper_config("mpc_ekf_cam1", "90to30").controller
    period = Fraction(1) / Fraction(mpc.rate_hz).limit_denominator(10**6)
    instants = [Fraction(str(mpc.control_start_s)), Fraction(str(mpc.preact_duration_s))]
    expected = period
    for x in instants:
        expected = Fraction(
            math.gcd(expected.numerator * x.denominator, x.numerator * expected.denominator),
            expected.denominator * x.denominator,
        )
    assert steps["estimator"] == Fraction(1, 50) and steps["controller"] == expected
    r = run_loaded(loaded, "inprocess", stop_time=Fraction(3, 2))
    ref = run_closed_loop(paper_config("mpc_ekf_cam1", "90to30"), stop_time=1.5)
    assert np.array_equal(r.data["plant.theta"], ref["theta"])
    assert np.array_equal(r.data["driver.i1"], ref["i1"])
    assert r.steps["estimator"] == 75 and r.steps["plant"] == 1500
    assert r.steps["controller"] == Fraction(3, 2) / expected


def test_reference_step_and_camera_dropout_events() -> None:
    loaded = _load("mpc_cam30_0to30")
    s = loaded.scenario
    events = (
        TimedEvent(Fraction(1, 2), "controller.theta_ref", "set", math.radians(40.0)),
        TimedEvent(Fraction(3, 10), "camera.frame", "override", None),
        TimedEvent(Fraction(6, 10), "camera.frame", "release"),
    )
    loaded.scenario = dataclasses.replace(s, events=events)
    r = run_loaded(loaded, "inprocess", stop_time=Fraction(1))
    t, frame = r.data["time"], r.data["camera.frame"]
    held = frame[(t >= 0.3) & (t < 0.6)]
    assert held.size and np.all(held == held[0])  # dropout: no new frame for 0.3 s
    assert frame[-1] > held[0]  # frames again after the release
    base = run_loaded(_load("mpc_cam30_0to30"), "inprocess", stop_time=Fraction(1))
    est = r.data["estimator.theta_hat"]
    assert np.array_equal(est[t < 0.3], base.data["estimator.theta_hat"][t < 0.3])


def test_failing_step_stops_with_component_and_time(tmp_path: Path) -> None:
    loaded = _load("onoff_0to30")
    ev = (TimedEvent(Fraction(1, 2), "estimator.theta_hat", "override", float("nan")),)
    loaded.scenario = dataclasses.replace(loaded.scenario, events=ev)
    csv = tmp_path / "results.csv"
    r = run_loaded(loaded, "inprocess", stop_time=Fraction(1), csv_path=csv)
    assert r.error is not None
    assert r.error.component == "controller"
    assert r.error.time == pytest.approx(0.5)
    assert "theta_hat" in str(r.error) and "not finite" in str(r.error)
    assert csv.read_text().count("\n") == 1 + r.data["time"].size
    assert r.data["time"][-1] == pytest.approx(0.5)


def _with(cfg, part: str, **changes):  # type: ignore[no-untyped-def]
    return dataclasses.replace(cfg, **{part: dataclasses.replace(getattr(cfg, part), **changes)})


@pytest.mark.parametrize(
    "case",
    [
        ("onoff", "90to30", None, {}),
        ("mpc_cam30", "0to30", "controller", {"rate_hz": 6.0}),
        ("mpc_ekf_cam1", "90to30", "controller", {"rate_hz": 8.0}),
        ("mpc_cam30", "90to30", "controller", {"jitter_s": 0.05, "jitter_seed": 5}),
        ("mpc_ekf_cam1", "0to30", "imu", {"rate_hz": 40.0}),
        ("mpc_ekf_cam1", "0to30", "imu", {"latency_s": 0.01}),
        ("mpc_ekf_cam1", "90to30", "camera", {"latency_s": 0.033}),
        ("mpc_cam5", "90to30", None, {}),
        ("mpc_ekf_cam1", "0to30", "camera", {"hold_rate_hz": 7.0}),
    ],
    ids=[
        "onoff",
        "mpc-6Hz",
        "mpc-8Hz",
        "mpc-jitter",
        "imu-40Hz",
        "imu-latency-10ms",
        "camera-1Hz-latency-33ms",
        "camera-5Hz",
        "camera-7Hz",
    ],
)
def test_scenario_steps_reproduce_the_reference_loop_at_any_rate(case) -> None:  # type: ignore[no-untyped-def]
    """Whatever the rates and latencies (periods off the millisecond grid, a jittered
    period, an IMU slower than the estimator, a latency that is not a whole number of
    periods, a camera held at instants between its frames), the scenario's steps give the 1 ms reference loop bit
    for bit under Gauss-Seidel exchange."""
    from capsule_cosim.harness.scenarios.catalogue import scenario_from_config

    strategy, maneuver, part, changes = case
    cfg = paper_config(strategy, maneuver)
    if part is not None:
        cfg = _with(cfg, part, **changes)
    import tempfile

    with tempfile.TemporaryDirectory(prefix="cosim-test-") as tmp:
        write_sources(scenario_from_config("case", cfg, "case"), Path(tmp) / "case")
        loaded = load_scenario(Path(tmp) / "case", backend="inprocess")
        r = run_loaded(loaded, "inprocess", stop_time=Fraction(3))
        loaded.cleanup()
    ref = run_closed_loop(cfg, stop_time=3.0)
    assert r.error is None
    assert np.array_equal(r.data["plant.theta"], ref["theta"])
    assert np.array_equal(r.data["estimator.theta_hat"], ref["theta_hat"])
