"""FMU and in-process backends agree exactly; fmpy.ssp.simulate_ssp agrees within tolerance."""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.harness import workspace
from capsule_cosim.harness.bench.fmpy_ssp import simulate_with_fmpy
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import load_scenario, pack, write_sources

FMPY_TOL_DEG = 25.0
"""Max |theta_master - theta_fmpy| over 3 s of on-off 90 -> 30 (measured 13 deg): fmpy
exchanges by Jacobi at 1 ms for everyone, so the on-off command reaches the drivers
9 ms earlier than with the master's 10 ms controller step, which shifts the phase of
the lightly damped oscillation; before the pre-actuation (t < 0.85 s) the two agree to
0.05 deg."""
FMPY_MEAN_TOL_DEG = 3.0
"""Gap between the mean pitch of the two over [1, 3] s, deg."""


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from capsule_cosim.harness.fmu.build import build_fmus

    build_fmus(workspace.fmu_dir())
    d = tmp_path_factory.mktemp("ssp")
    out = {}
    for name in ("mpc_ekf_cam1_90to30", "onoff_90to30"):
        write_sources(paper_scenario(name), d / name)
        out[name] = pack(d / name, d / f"{name}.ssp", workspace.fmu_dir())
    return d


def test_fmu_and_inprocess_backends_identical(archive: Path) -> None:
    name = "mpc_ekf_cam1_90to30"
    fmu = load_scenario(archive / f"{name}.ssp", backend="fmu")
    inp = load_scenario(archive / name, backend="inprocess")
    try:
        a = run_loaded(fmu, "fmu", stop_time=Fraction(3))
        b = run_loaded(inp, "inprocess", stop_time=Fraction(3))
    finally:
        fmu.cleanup()
    assert a.error is None and b.error is None
    assert a.data.keys() == b.data.keys() and "plant.theta" in a.data
    assert a.data["time"].size and a.data["time"][-1] == pytest.approx(3.0)  # all recorded
    for key in a.data:
        assert np.array_equal(a.data[key], b.data[key]), key


def test_fmpy_simulate_ssp_agrees(archive: Path) -> None:
    name = "onoff_90to30"
    res = simulate_with_fmpy(archive / f"{name}.ssp", 3.0, 1e-3)
    loaded = load_scenario(archive / name, backend="inprocess")
    r = run_loaded(loaded, "inprocess", stop_time=Fraction(3))
    t = r.data["time"]
    # fmpy stamps row t with the outputs of t + h
    theta_fmpy = np.interp(t, res["time"] + 1e-3, res["plant.theta"])
    diff = np.degrees(np.abs(theta_fmpy - r.data["plant.theta"]))
    assert diff[t < 0.85].max() < 0.05  # before any actuation
    late = t >= 1.0
    mean_gap = math.degrees(abs(np.mean(theta_fmpy[late]) - np.mean(r.data["plant.theta"][late])))
    print(f"max |dtheta| vs fmpy: {diff.max():.2f} deg, mean gap over [1, 3] s: {mean_gap:.2f} deg")
    assert mean_gap < FMPY_MEAN_TOL_DEG
    assert diff.max() < FMPY_TOL_DEG


def test_failing_fmu_step_reports_component_time_and_log(archive: Path) -> None:
    import dataclasses

    from capsule_cosim.harness.master import TimedEvent

    loaded = load_scenario(archive / "onoff_90to30.ssp", backend="fmu")
    ev = (TimedEvent(Fraction(1, 2), "estimator.theta_hat", "override", float("nan")),)
    loaded.scenario = dataclasses.replace(loaded.scenario, events=ev)
    try:
        r = run_loaded(loaded, "fmu", stop_time=Fraction(1))
    finally:
        loaded.cleanup()
    assert r.error is not None and r.error.component == "controller"
    assert "t = 0.500000 s" in str(r.error)
    assert "FMU log:" in str(r.error) and "theta_hat = nan" in str(r.error)
    assert r.data["time"][-1] == 0.5
