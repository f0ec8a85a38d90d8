"""The scenarios' communication steps: whole base steps, and every sample fresh under
either exchange order (libcosim's Jacobi rule crosses a link at the lcm of its steps)."""

from __future__ import annotations

import dataclasses
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest

from capsule_cosim.components.closed_loop import LoopConfig, paper_config
from capsule_cosim.harness.scenarios.catalogue import (
    BASE_STEP,
    CONNECTIONS,
    HELD_FROM_SAMPLE,
    fresh_source_step,
    sampling_instants,
    scenario_from_config,
)

MS = Fraction(1, 1000)


def _with(cfg: LoopConfig, part: str, **changes: Any) -> LoopConfig:
    return dataclasses.replace(cfg, **{part: dataclasses.replace(getattr(cfg, part), **changes)})


def _steps(cfg: LoopConfig) -> dict[str, Fraction]:
    return {c.name: c.step for c in scenario_from_config("s", cfg, "s").components}


def test_paper_steps() -> None:
    assert _steps(paper_config("mpc_cam30", "0to30")) == {
        "imu": 20 * MS,
        "camera": MS,
        "estimator": 20 * MS,
        "controller": 100 * MS,
        "driver": MS,
        "plant": MS,
    }
    # 50 ms: the pre-actuation starts at 0.85 s; the 20 ms estimate crosses every
    # 100 ms under Jacobi exchange, at each MPC instant
    assert _steps(paper_config("mpc_ekf_cam1", "90to30"))["controller"] == 50 * MS
    assert _steps(paper_config("mpc_ekf_cam1", "90to30"))["estimator"] == 20 * MS
    # the 100 Hz on-off logic reads a 50 Hz estimate: the estimate steps with it
    steps = _steps(paper_config("onoff", "0to30"))
    assert steps["controller"] == steps["estimator"] == steps["imu"] == 10 * MS


@pytest.mark.parametrize(
    ("part", "changes", "expected"),
    [
        ("controller", {"rate_hz": 6.0}, {"controller": MS, "estimator": MS, "imu": MS}),
        ("controller", {"rate_hz": 7.0}, {"controller": MS, "estimator": MS, "imu": MS}),
        ("controller", {"rate_hz": 8.0}, {"controller": 125 * MS, "estimator": 5 * MS}),
        ("controller", {"jitter_s": 0.05}, {"controller": MS, "estimator": MS, "imu": MS}),
        # a ramped command moves between the MPC's instants
        ("controller", {"command_ramp": 1}, {"controller": MS, "estimator": MS, "imu": MS}),
        ("imu", {"rate_hz": 60.0}, {"imu": MS}),
        ("imu", {"rate_hz": 40.0}, {"imu": 5 * MS, "estimator": 20 * MS}),
        # a latency that is not a whole number of periods is resolved by the step
        ("imu", {"latency_s": 0.01}, {"imu": 10 * MS}),
        ("imu", {"latency_jitter_s": 0.005}, {"imu": MS}),
        # the 1 Hz held camera: its frames are held at its hold instants, read by the
        # 50 Hz estimator (the step is reduced to the estimator's)
        ("camera", {}, {"camera": 20 * MS}),
        ("camera", {"latency_s": 0.033}, {"camera": MS}),
        ("camera", {"latency_s": 0.1}, {"camera": 20 * MS}),
        # held at 7 Hz, a held frame was acquired between two holds (30 fps)
        ("camera", {"hold_rate_hz": 7.0}, {"camera": MS}),
        ("camera", {"hold_rate_hz": 30.0}, {"camera": MS}),
        ("camera", {"latency_jitter_s": 0.01}, {"camera": MS}),
    ],
)
def test_steps_follow_the_rates(
    part: str, changes: dict[str, Any], expected: dict[str, Fraction]
) -> None:
    steps = _steps(_with(paper_config("mpc_ekf_cam1", "0to30"), part, **changes))
    assert {k: steps[k] for k in expected} == expected


@pytest.mark.parametrize("rate", [5.0, 6.0, 7.5, 8.0, 9.0, 12.5, 20.0, 25.0])
@pytest.mark.parametrize("maneuver", ["0to30", "90to30"])
def test_every_link_reaches_every_sample(rate: float, maneuver: str) -> None:
    """No link from a sensor or estimator leaves a consumer's sample without its source's
    latest value, and every step is a whole number of base steps."""
    cfg = _with(paper_config("mpc_ekf_cam1", maneuver), "controller", rate_hz=rate)
    steps = _steps(cfg)
    roles = {"imu": cfg.imu, "estimator": cfg.estimator, "controller": cfg.controller}
    assert all(s % BASE_STEP == 0 for s in steps.values())
    links = [(s, d) for s, _, d, _ in CONNECTIONS if s in HELD_FROM_SAMPLE and d in roles]
    assert {d for _, d in links} == {"estimator", "controller"}
    for src, dst in links:
        instants = sampling_instants(dst, roles[dst])
        reduced = fresh_source_step(steps[src], steps[dst], instants)
        assert reduced == steps[src] or steps[src] == BASE_STEP


def test_fresh_source_step_rule() -> None:
    # a 20 ms estimate for a 125 ms MPC: crossing every 500 ms -> 5 ms
    assert fresh_source_step(20 * MS, 125 * MS, [125 * MS, Fraction(1)]) == 5 * MS
    # for a 100 ms MPC at multiples of 100 ms: kept
    assert fresh_source_step(20 * MS, 100 * MS, [100 * MS, Fraction(1)]) == 20 * MS
    # a source outlasting its consumer's step is read a step late under Gauss-Seidel
    assert fresh_source_step(20 * MS, 10 * MS, [100 * MS]) == 10 * MS


def test_the_steps_of_every_generated_scenario_are_rederived_unchanged() -> None:
    from capsule_cosim.harness.scenarios.catalogue import (
        SCENARIO_NAMES,
        paper_scenario,
        rederive_steps,
    )

    for name in SCENARIO_NAMES:
        s = paper_scenario(name)
        assert rederive_steps(s) == s, name


def test_a_rate_given_for_a_run_moves_the_steps_and_runs_as_the_reference(
    tmp_path: Path,
) -> None:
    """``--param controller.rate_hz=6`` on a 10 Hz archive: the controller, estimator and
    IMU step at 1 ms, and the run is the 1 ms reference loop at 6 Hz bit for bit."""
    import numpy as np

    from capsule_cosim.components.closed_loop import run_closed_loop
    from capsule_cosim.harness.run.assemble import run_loaded
    from capsule_cosim.harness.run.overrides import apply_overrides
    from capsule_cosim.harness.scenarios.catalogue import paper_scenario
    from capsule_cosim.harness.ssp import load_scenario, write_sources

    write_sources(paper_scenario("mpc_cam30_0to30"), tmp_path / "s")
    loaded = apply_overrides(
        load_scenario(tmp_path / "s", backend="inprocess"), ["controller.rate_hz=6"]
    )
    steps = {c.name: c.step for c in loaded.scenario.components}
    assert steps["controller"] == steps["estimator"] == steps["imu"] == MS
    r = run_loaded(loaded, "inprocess", stop_time=Fraction(3))
    loaded.cleanup()
    cfg = _with(paper_config("mpc_cam30", "0to30"), "controller", rate_hz=6.0)
    ref = run_closed_loop(cfg, stop_time=3.0)
    assert r.error is None and np.array_equal(r.data["plant.theta"], ref["theta"])


@pytest.mark.parametrize(
    ("override", "part", "changes"),
    [
        ("camera.latency_s=0.033", "camera", {"latency_s": 0.033}),
        ("imu.latency_s=0.01", "imu", {"latency_s": 0.01}),
        # No p/q with q <= 1e6 is this latency: the sensor keeps it on its own clock.
        ("camera.latency_s=0.0333333", "camera", {"latency_s": 0.0333333}),
        ("imu.latency_s=0.0200001", "imu", {"latency_s": 0.0200001}),
    ],
)
def test_a_latency_given_for_a_run_moves_the_sensor_steps_and_runs_as_the_reference(
    tmp_path: Path, override: str, part: str, changes: dict[str, Any]
) -> None:
    """A latency that is not a whole number of the sensor's steps, given for one run of
    the 1 Hz-camera archive (camera and IMU at 20 ms), moves that sensor's step, and the
    run is the 1 ms reference loop with that latency bit for bit."""
    import numpy as np

    from capsule_cosim.components.closed_loop import run_closed_loop
    from capsule_cosim.harness.run.assemble import run_loaded
    from capsule_cosim.harness.run.overrides import apply_overrides
    from capsule_cosim.harness.scenarios.catalogue import paper_scenario
    from capsule_cosim.harness.ssp import load_scenario, write_sources

    write_sources(paper_scenario("mpc_ekf_cam1_0to30"), tmp_path / "s")
    loaded = apply_overrides(load_scenario(tmp_path / "s", backend="inprocess"), [override])
    steps = {c.name: c.step for c in loaded.scenario.components}
    assert steps[part] < 20 * MS
    r = run_loaded(loaded, "inprocess", stop_time=Fraction(3))
    loaded.cleanup()
    ref = run_closed_loop(_with(paper_config("mpc_ekf_cam1", "0to30"), part, **changes), 3.0)
    assert r.error is None
    assert np.array_equal(r.data["estimator.theta_hat"], ref["theta_hat"])
    assert np.array_equal(r.data["plant.theta"], ref["theta"])


@pytest.mark.parametrize("strategy", ["mpc_cam30", "mpc_ekf_cam1"])
def test_a_target_given_for_a_run_moves_the_notch_and_runs_as_the_reference(
    tmp_path: Path, strategy: str
) -> None:
    """``--param controller.theta_ref`` at 10 deg on a 30 deg archive: the estimator's
    notch moves to the pitch mode at 10 deg, and the run is the loop generated for that
    target (``paper_config(..., theta_ref=...)``) bit for bit; a notch given with it is
    kept."""
    import math

    import numpy as np

    from capsule_cosim.components.closed_loop import operating_mode_hz, run_closed_loop
    from capsule_cosim.harness.run.assemble import run_loaded
    from capsule_cosim.harness.run.overrides import apply_overrides
    from capsule_cosim.harness.scenarios.catalogue import paper_scenario
    from capsule_cosim.harness.ssp import load_scenario, write_sources

    target = math.radians(10.0)
    write_sources(paper_scenario(f"{strategy}_0to30"), tmp_path / "s")
    loaded = apply_overrides(
        load_scenario(tmp_path / "s", backend="inprocess"), [f"controller.theta_ref={target!r}"]
    )
    notch = loaded.scenario.component("estimator").parameter("notch_hz")
    cfg = paper_config(strategy, "0to30", theta_ref=target)
    assert notch == operating_mode_hz(cfg.controller, target) == cfg.estimator.notch_hz
    assert float(notch) == pytest.approx(2.36, abs=0.01)  # type: ignore[arg-type]
    r = run_loaded(loaded, "inprocess", stop_time=Fraction(4))
    loaded.cleanup()
    ref = run_closed_loop(cfg, stop_time=4.0)
    assert r.error is None and np.array_equal(r.data["plant.theta"], ref["theta"])

    kept = apply_overrides(
        load_scenario(tmp_path / "s", backend="inprocess"),
        [f"controller.theta_ref={target!r}", "estimator.notch_hz=4.0"],
    )
    assert kept.scenario.component("estimator").parameter("notch_hz") == 4.0
    kept.cleanup()
