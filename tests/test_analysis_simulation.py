"""The lifted model of the sampled loop against the nonlinear simulation.

* The decay of the residual pitch oscillation: for each of the paper's MPC cases
  (0 -> 30 deg, ``capsule-cosim run --backend inprocess``), the RMS of theta about its
  mean over consecutive windows, from ``SETTLE_S`` after the pitch has first come
  within the settling band until it falls to the noise floor, fitted as ``exp(-sigma t)``,
  must lie within a factor ``RATE_FACTOR`` of the same statistic of the lifted loop's
  :func:`capsule_cosim.harness.analysis.linear_response`.
* The verdict "settles within the 20 s trial": over a sample of map cells (both
  estimators, every MPC rate of 5-25 Hz and every camera rate of 1-30 Hz twice, and the
  paper's three cases), the prediction of
  :func:`capsule_cosim.harness.analysis.predict_settling` must agree with the simulation
  (through the master, the scenario seeds) in at least ``AGREEMENT`` of the cells.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.components.closed_loop import LoopConfig, paper_config
from capsule_cosim.harness import analysis as an
from capsule_cosim.harness.analysis.outputs import OUTPUT_FILES
from capsule_cosim.harness.cli.main import main as cli_main
from capsule_cosim.harness.robustness.cases import run_case

STOP_TIME_S = 20.0
SETTLE_S = 1.0
"""Envelope fit starts this long after the pitch has first come within BAND_DEG, s."""
BAND_DEG = 2.5
"""The settling band, deg."""
WINDOW_S = 0.5
"""Length of one envelope window, s (several periods of the 5.3 Hz pitch mode)."""
NOISE_FLOOR_DEG = 0.25
"""The fit ends at the first window whose RMS is below this, deg."""
RATE_FACTOR = 2.0
"""Simulated and predicted envelope decay rates agree if their ratio is in [1/2, 2]."""
AGREEMENT = 0.9
"""Least share of sampled cells whose predicted and simulated verdicts agree."""
MPC_RATES = (5.0, 6.0, 8.0, 10.0, 12.5, 15.0, 20.0, 25.0)
CAMERA_RATES = (1.0, 2.0, 3.0, 5.0, 6.0, 10.0, 15.0, 30.0)
STRATEGY = {"camera_only": "mpc_cam30", "ekf": "mpc_ekf_cam1"}
"""The paper strategy whose 0 -> 30 deg configuration each estimator's cells start from."""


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


def _decay(centres: np.ndarray, rms: np.ndarray) -> float:
    """sigma (1/s) of the least-squares fit ``rms ~ exp(-sigma t)``."""
    return -float(np.polyfit(centres, np.log(rms), 1)[0])


@pytest.mark.slow
@pytest.mark.parametrize("strategy", list(an.PAPER_CASES))
def test_lifted_model_predicts_the_decay_of_the_residual_oscillation(
    strategy: str, tmp_path: Path
) -> None:
    scenario = f"{strategy}_0to30"
    case = an.paper_case(strategy)
    pred = an.predict_settling(case)
    metrics, time, theta = _run(scenario, tmp_path / scenario)

    # the residual oscillation: from SETTLE_S after the pitch first reaches the band
    t0 = float(str(metrics["control_start_s"]))
    near = (time >= t0) & (np.abs(theta - case.theta_ref) <= math.radians(BAND_DEG))
    start = float(time[np.argmax(near)]) + SETTLE_S
    centres, rms = _envelope(time, theta, start, math.radians(NOISE_FLOOR_DEG))
    assert len(rms) >= 6, f"{strategy}: only {len(rms)} windows above the noise floor"
    sigma_sim = _decay(centres, rms)
    at_zero = dataclasses.replace(case, mpc=dataclasses.replace(case.mpc, control_start_s=0.0))
    t_lin, th_lin, _ = an.linear_response(
        at_zero, {"theta": math.radians(1.0)}, SETTLE_S + WINDOW_S * len(rms)
    )
    sigma_lin = _decay(*_envelope(t_lin, th_lin, SETTLE_S, 0.0, len(rms)))
    msg = (
        f"{strategy}: envelope decay {sigma_lin:.4f} 1/s predicted, {sigma_sim:.4f} 1/s "
        f"simulated over {len(rms)} windows; lifted sigma {pred.decay_rate:.4f} 1/s"
    )
    print(msg)
    assert sigma_lin > 0.0 and sigma_sim > 0.0, msg
    assert 1.0 / RATE_FACTOR <= sigma_sim / sigma_lin <= RATE_FACTOR, msg


Cell = tuple[str, float, float, float, float | None]
"""(estimator, MPC rate Hz, camera rate Hz, target deg, pitch-rate weight or None)."""
RATE_WEIGHTED = (
    ("camera_only", 6.0, 30.0, 10.0, 0.1),
    ("ekf", 6.0, 1.0, 10.0, 0.1),
    ("camera_only", 7.0, 30.0, 15.0, 0.1),
    ("ekf", 7.0, 1.0, 15.0, 0.1),
)
"""Cells with the pitch-rate weight the design leaves out, at targets where the lifted
loop is then unstable (``envelope.csv``), so that both verdicts are sampled: the design's
map predicts every cell to settle (docs/analysis.md)."""


def sampled_cells(seed: int = 0) -> list[Cell]:
    """Per estimator, two seeded pairings of every MPC rate with every camera rate (each
    rate twice) at 30 deg with the design's weights, plus the paper's cases and
    :data:`RATE_WEIGHTED`."""
    rng = np.random.default_rng(seed)
    cells: list[Cell] = [
        ("camera_only", 10.0, 30.0, 30.0, None),
        ("camera_only", 10.0, 5.0, 30.0, None),
        ("ekf", 10.0, 1.0, 30.0, None),
        *RATE_WEIGHTED,
    ]
    for est in STRATEGY:
        for _ in range(2):
            for fm, k in zip(MPC_RATES, rng.permutation(len(CAMERA_RATES)), strict=True):
                cell = (est, fm, CAMERA_RATES[int(k)], 30.0, None)
                if cell not in cells:
                    cells.append(cell)
    return cells


def cell_config(
    estimator: str,
    mpc_rate_hz: float,
    camera_rate_hz: float,
    target_deg: float = 30.0,
    q_omega: float | None = None,
) -> LoopConfig:
    """The paper's 0 -> ``target_deg`` configuration of the estimator with the rates
    (and the pitch-rate weight, when given) replaced."""
    cfg = paper_config(STRATEGY[estimator], "0to30", theta_ref=math.radians(target_deg))
    mpc = dataclasses.replace(cfg.controller, rate_hz=mpc_rate_hz)
    if q_omega is not None:
        mpc = dataclasses.replace(mpc, Q_omega=q_omega)
    return dataclasses.replace(
        cfg,
        controller=mpc,
        camera=dataclasses.replace(cfg.camera, hold_rate_hz=camera_rate_hz),
    )


def _verdicts(cell: Cell) -> tuple[bool, float, bool, float | None]:
    """(predicted settled, predicted time s, simulated settled, simulated time s) of a cell."""
    cfg = cell_config(*cell)
    pred = an.predict_settling(an.LoopCase.from_loop_config(cfg))
    start = cfg.controller.control_start_s
    sim = run_case(cfg, STOP_TIME_S)
    return (
        pred.settles_within(STOP_TIME_S, start),
        pred.settling_time,
        sim.settling_time_s is not None,
        sim.settling_time_s,
    )


@pytest.mark.slow
@pytest.mark.long
def test_predicted_settling_verdict_agrees_with_the_simulation() -> None:
    cells = sampled_cells()
    design = [c for c in cells if c[4] is None]
    assert len(design) >= 20
    assert {c[0] for c in design} == set(STRATEGY)
    assert {c[1] for c in design} == set(MPC_RATES)
    assert {c[2] for c in design} == set(CAMERA_RATES)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork")) as pool:
        results = list(pool.map(_verdicts, cells))
    assert {p for p, _, _, _ in results} == {True, False}  # both verdicts predicted
    agree = [p == s for p, _, s, _ in results]
    lines = [
        f"{est:12s} MPC {fm:5.1f} Hz camera {fc:5.1f} Hz {tg:4.1f} deg"
        f"{'' if qo is None else f' Q_omega {qo:g}'}: predicted "
        f"{'settles' if p else 'unsettled'} ({tp:.3g} s), simulated "
        f"{'settles' if s else 'unsettled'} ({ts} s){'' if ok else '  <-- disagree'}"
        for (est, fm, fc, tg, qo), (p, tp, s, ts), ok in zip(cells, results, agree, strict=True)
    ]
    share = sum(agree) / len(agree)
    print("\n".join(lines))
    print(f"agreement {sum(agree)}/{len(agree)} = {share:.1%}")
    assert share >= AGREEMENT, f"agreement {sum(agree)}/{len(agree)} = {share:.1%}"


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
            "--no-margins",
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


MARGIN_COLUMNS = (
    "delay_margin_input_s",
    "delay_margin_measurement_s",
    "delay_search_max_s",
    "gain_low",
    "gain_high",
    "decay_rate_1_s",
    "path_gain",
    "initial_deviation_deg",
    "predicted_settling_s",
    "predicted_settles",
)


@pytest.mark.slow
@pytest.mark.long
def test_analyze_command_writes_the_margins(tmp_path: Path) -> None:
    out = tmp_path / "analysis"
    args = ["analyze", "--out", str(out), "--step-deg", "45", "--mpc-rates", "10"]
    args += ["--camera-rates", "30,5", "--max-delay-s", "0.04", "--jobs", "2"]
    assert cli_main(args) == 0
    # every file analyze checks in --out before it writes, and no other
    assert {p.name for p in out.iterdir()} == set(OUTPUT_FILES)
    with (out / "paper_cases.csv").open() as fh:
        paper = {r["case"]: r for r in csv.DictReader(fh)}
    with (out / "stability_map.csv").open() as fh:
        cells = {(r["estimator"], r["camera_rate_hz"]): r for r in csv.DictReader(fh)}
    assert len(cells) == 4
    for row in (*paper.values(), *cells.values()):
        for col in MARGIN_COLUMNS:
            assert row[col] != "", col
        assert float(row["delay_search_max_s"]) == 0.04
        assert float(row["delay_margin_input_s"]) >= 0.0
    with (out / "envelope.csv").open() as fh:
        envelope = list(csv.DictReader(fh))
    assert len(envelope) == 3 * 9 * 5 * 4
    # the map's camera-only cells at 10 Hz are the paper's camera-only cases
    for case, camera in (("mpc_cam30", "30"), ("mpc_cam5", "5")):
        for col in ("decay_rate_1_s", "gain_high", "predicted_settling_s", "predicted_settles"):
            assert cells["camera_only", camera][col] == paper[case][col], (case, col)


def test_analyze_rejects_a_bad_process_count(tmp_path: Path) -> None:
    assert cli_main(["analyze", "--out", str(tmp_path / "a"), "--jobs", "0"]) == 2
