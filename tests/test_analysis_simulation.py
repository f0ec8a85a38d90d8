"""The lifted model of the sampled loop against the nonlinear simulation (``capsule-cosim run``).

For each of the paper's MPC cases (0 -> 30 deg) the exact linear periodic model of the
sampled loop (:func:`capsule_cosim.harness.analysis.lifted_loop`) predicts how the pitch
oscillation decays or grows; the nonlinear co-simulation, run through ``capsule-cosim run
--backend inprocess``, shows it. Two checks, both for every case:

* The decay (or growth) rate of the oscillation envelope: the RMS of theta about its
  mean over consecutive windows, from ``SKIP_S`` after control start until it falls to
  the noise floor, fitted as ``exp(sigma t)``. The simulated sigma must have the sign of
  the lifted model's and lie within a factor ``RATE_FACTOR`` of it; the prediction is the
  same statistic of :func:`capsule_cosim.harness.analysis.linear_response` (the lifted
  loop's time response from a pitch deviation) over the same windows.
* The verdict: a lifted spectral radius per T_s below ``1 - MARGIN`` (stable) must settle
  within the run, above ``1 + MARGIN`` (unstable) must not; within the band (marginal)
  either outcome agrees.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.harness import analysis as an
from capsule_cosim.harness.cli.main import main as cli_main

STOP_TIME_S = 20.0
MARGIN = 0.02
"""|rho per T_s - 1| below this is marginal: either verdict of the simulation agrees."""
SETTLES = {"stable": {True}, "unstable": {False}, "marginal": {True, False}}
"""Simulation outcomes (settled or not) that agree with each lifted verdict."""
SKIP_S = 2.0
"""Envelope fit starts this long after control start, s: past the large step's transient
(current and slew limits), where the loop is in its linear regime."""
WINDOW_S = 0.5
"""Length of one envelope window, s (several periods of the 5.3 Hz pitch mode)."""
NOISE_FLOOR_DEG = 0.25
"""The fit ends at the first window whose RMS is below this, deg: the sensor noise keeps
0.1-0.2 deg of residual oscillation in a settled loop."""
RATE_FACTOR = 2.0
"""Simulated and predicted envelope rates agree if their ratio is in [1/2, 2]."""
PAPER_EXPECTATION = {"mpc_cam30": True, "mpc_cam5": False, "mpc_ekf_cam1": True}


def _run(name: str, out: Path) -> tuple[dict[str, object], np.ndarray, np.ndarray]:
    """``capsule-cosim run``: its metrics, time (s) and plant pitch (rad)."""
    code = cli_main(
        [
            "run",
            name,
            "--backend",
            "inprocess",
            "--stop-time",
            str(STOP_TIME_S),
            "--out",
            str(out),
            "--no-plot",
        ]
    )
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    data = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    return metrics, data[:, header.index("time")], data[:, header.index("plant.theta")]


def _envelope(
    time: np.ndarray, theta: np.ndarray, start: float, floor: float, count: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (s) and RMS about the mean (rad) of consecutive windows of WINDOW_S from
    ``start``, up to ``count`` windows or the first one below ``floor`` (rad)."""
    centres: list[float] = []
    rms: list[float] = []
    lo = start
    while lo + WINDOW_S <= time[-1] + 1e-9 and (count is None or len(rms) < count):
        sel = (time >= lo - 1e-9) & (time < lo + WINDOW_S - 1e-9)
        value = float(np.std(theta[sel]))
        if value < floor:
            break
        centres.append(lo + WINDOW_S / 2)
        rms.append(value)
        lo += WINDOW_S
    return np.array(centres), np.array(rms)


def _rate(centres: np.ndarray, rms: np.ndarray) -> float:
    """sigma (1/s) of the least-squares fit ``rms ~ exp(sigma t)``."""
    return float(np.polyfit(centres, np.log(rms), 1)[0])


def _verdict(rho: float) -> str:
    if rho < 1.0 - MARGIN:
        return "stable"
    if rho > 1.0 + MARGIN:
        return "unstable"
    return "marginal"


@pytest.mark.slow
@pytest.mark.parametrize("strategy", list(an.PAPER_CASES))
def test_lifted_model_predicts_the_simulated_envelope_and_verdict(
    strategy: str, tmp_path: Path
) -> None:
    scenario = f"{strategy}_0to30"
    case = an.paper_case(strategy)
    rho = an.lifted_loop(case).spectral_radius_per_sample
    metrics, time, theta = _run(scenario, tmp_path / scenario)
    settled = bool(metrics["settled"])

    start = float(str(metrics["control_start_s"])) + SKIP_S
    centres, rms = _envelope(time, theta, start, math.radians(NOISE_FLOOR_DEG))
    assert len(rms) >= 3, f"{strategy}: only {len(rms)} windows above the noise floor"
    sigma_sim = _rate(centres, rms)
    at_zero = dataclasses.replace(case, mpc=dataclasses.replace(case.mpc, control_start_s=0.0))
    t_lin, th_lin, _ = an.linear_response(
        at_zero, {"theta": math.radians(1.0)}, SKIP_S + WINDOW_S * len(rms)
    )
    sigma_lin = _rate(*_envelope(t_lin, th_lin, SKIP_S, 0.0, len(rms)))

    msg = (
        f"{strategy}: lifted rho = {rho:.4f} per T_s ({_verdict(rho)}), envelope rate "
        f"{sigma_lin:.4f} 1/s predicted, {sigma_sim:.4f} 1/s simulated over {len(rms)} windows; "
        f"simulation {'settled' if settled else 'did not settle'} "
        f"(settling {metrics['settling_time_s']} s), "
        f"paper: {'stable' if PAPER_EXPECTATION[strategy] else 'unstable'}"
    )
    print(msg)
    assert 1.0 / RATE_FACTOR <= sigma_sim / sigma_lin <= RATE_FACTOR, msg
    assert settled in SETTLES[_verdict(rho)], msg


def test_analyze_command_writes_every_output(tmp_path: Path) -> None:
    out = tmp_path / "analysis"
    code = cli_main(
        [
            "analyze",
            "--out",
            str(out),
            "--step-deg",
            "15",
            "--mpc-rates",
            "8",
            "--camera-rates",
            "5,30",
            "--no-gain-range",
        ]
    )
    assert code == 0
    for name in (
        "operating_points.csv",
        "stability_map.csv",
        "paper_cases.csv",
        "pole_map.png",
        "bode_30deg.png",
        "stability_map.png",
        "README.md",
    ):
        assert (out / name).is_file(), name
    header = (out / "stability_map.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["mpc_rate_hz", "camera_rate_hz", "estimator", "spectral_radius", "stable"]
    ops = (out / "operating_points.csv").read_text().splitlines()
    assert len(ops) == 1 + 2 * 7
    for col in (
        "theta0_deg",
        "mode",
        "i0_a",
        "wn_rad_s",
        "zeta",
        "controllable",
        "observable_theta",
    ):
        assert col in ops[0].split(",")
    assert math.isfinite(float(ops[3].split(",")[2]))
