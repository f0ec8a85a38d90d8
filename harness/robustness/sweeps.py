"""The robustness checks of the closed loop, as sweeps over cases (`capsule-cosim robustness`).

Each sweep varies one thing the paper's outcomes must not depend on, and records the
settling time of every case (s from control start; empty: not settled in the 20 s
trial). The verdicts are judged from these tables by :mod:`.verdicts`.

* ``exchange``: the eight paper scenarios under Gauss-Seidel and Jacobi exchange;
* ``substep``: the plant's RK4 sub-step 1, 0.5, 0.25, 0.1 ms;
* ``latency``: a camera latency of 33 ms (one frame), both exchange orders;
* ``jitter``: the MPC period drawn uniformly in 100-150 ms (the paper's loop time),
  both exchange orders;
* ``mpc_rate``: the paper's MPC rates 6-10 Hz, each held over the trial, both orders;
* ``horizon``: the MPC's prediction horizon N_p from 0.5 to 4 s (the paper does not
  state it), camera 30 Hz and the EKF, both maneuvers, both orders;
* ``camera_rate``: camera-only MPC from 0 to 30 deg at 1-30 Hz over five camera seeds,
  with the residual oscillation and the lifted loop's radius at each rate;
* ``seeds``: 20 (IMU, camera) seed pairs for the eight scenarios;
* ``targets``: targets 10-60 deg from 0 and from 90 deg, camera 30 Hz and the EKF;
* ``rate_targets``: targets 10-40 deg at each of the paper's MPC rates 6-10 Hz held
  fixed, and with the period drawn in 100-150 ms, camera 30 Hz and the EKF, from 0 and
  from 90 deg;
* ``command_ramp``: the ``rate_targets`` grid with the command ramped from one MPC
  instant to the next (``MpcParams.command_ramp``) instead of held;
* ``torque_scale``: the plant's torque-map scale alpha 0.9-1.1 against the controller's
  1.0 (paper III-A: remanence, tolerances, idealisations), camera 30 Hz and the EKF;
* ``acc_offset``: the EKF with accelerometer zero-g offsets over the ICM-20948's
  board-level tolerance (+-50 mg per axis), which its state [theta, b_g] does not hold;
* ``feedback_gain``: camera-only MPC at 3-30 Hz, and at 30 Hz with a 33 ms latency in
  Jacobi order, with the pitch weight Q_theta raised up to 1e5-fold and the estimate's
  low-pass widened from 1 to 3 and 6 Hz, at the model's contact damping and at two from
  the upper part of the literature's range: whether any feedback strength or bandwidth
  gives the paper's camera-rate threshold (30 Hz settles, 5 Hz does not) with camera
  30 Hz in its band; and once per design at 30 Hz without the camera's noise, which
  tells a residual the noise drives from one the climb leaves;
* ``stress``: camera 30 Hz and the EKF over 200 joint draws of target (10-40 deg),
  maneuver, exchange order, plant sub-step, camera latency (0-33 ms), MPC rate or
  jittered period, and seeds: what holds when everything varies at once.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capsule_cosim.components.closed_loop import (
    MANEUVERS,
    STRATEGIES,
    LoopConfig,
    operating_pattern,
    paper_config,
)
from capsule_cosim.components.dynamics import pitch_mode_hz
from capsule_cosim.components.parameters import DIAGONAL, G
from capsule_cosim.harness.analysis.lifted_loop import lifted_loop
from capsule_cosim.harness.analysis.loop_case import LoopCase
from capsule_cosim.harness.paper.worker import init_worker, stop_pool, workers_starting
from capsule_cosim.harness.robustness.cases import run_case
from capsule_cosim.harness.scenarios.catalogue import STOP_TIME

STOP_TIME_S = float(STOP_TIME)
"""Trial length, s: the paper scenarios' (paper IV-D)."""
CAMERA_RATES_HZ = (1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0, 30.0)
CAMERA_SEEDS = (2, 7, 11, 13, 17)
SEED_PAIRS = tuple((imu, cam) for imu, cam in zip(range(1, 21), range(101, 121), strict=True))
TARGETS_DEG = (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0)
SUBSTEPS_S = (1e-3, 5e-4, 2.5e-4, 1e-4)
MPC_RATES_HZ = (6.0, 7.0, 8.0, 9.0, 10.0)
"""The paper's MPC rates (6-10 Hz, QP 100-150 ms), each held fixed over the trial."""
CLOSED_LOOP = ("mpc_cam30", "mpc_ekf_cam1")
EXCHANGES = ("gauss-seidel", "jacobi")


@dataclass(frozen=True)
class Case:
    """One row of a sweep: what varies (``labels``) and the loop it runs.

    Attributes
    ----------
    sweep : str
        Sweep name.
    labels : dict
        The values that identify the case (strategy, maneuver, the varied quantity).
    config : LoopConfig
        The loop.
    exchange : str
        Exchange order of the master.
    """

    sweep: str
    labels: dict[str, Any]
    config: LoopConfig
    exchange: str = "gauss-seidel"
    loop_figures: bool = False
    """Also record the residual oscillation and the lifted loop's spectral radius."""


def _with(cfg: LoopConfig, part: str, **changes: Any) -> LoopConfig:
    """``cfg`` with fields of one of its parameter sets changed."""
    return dataclasses.replace(cfg, **{part: dataclasses.replace(getattr(cfg, part), **changes)})


def _paper_cases() -> Iterator[tuple[str, str, LoopConfig]]:
    for strategy in STRATEGIES:
        for maneuver in MANEUVERS:
            yield strategy, maneuver, paper_config(strategy, maneuver)


def exchange_cases() -> Iterator[Case]:
    for strategy, maneuver, cfg in _paper_cases():
        for exchange in EXCHANGES:
            labels = {"strategy": strategy, "maneuver": maneuver, "exchange": exchange}
            yield Case("exchange", labels, cfg, exchange)


def substep_cases() -> Iterator[Case]:
    for strategy in CLOSED_LOOP:
        for maneuver in MANEUVERS:
            for h in SUBSTEPS_S:
                cfg = _with(paper_config(strategy, maneuver), "plant", substep_s=h)
                yield Case(
                    "substep", {"strategy": strategy, "maneuver": maneuver, "substep_s": h}, cfg
                )


def latency_cases() -> Iterator[Case]:
    for strategy in CLOSED_LOOP:
        for maneuver in MANEUVERS:
            for exchange in EXCHANGES:
                cfg = _with(paper_config(strategy, maneuver), "camera", latency_s=0.033)
                labels = {"strategy": strategy, "maneuver": maneuver, "exchange": exchange}
                yield Case("latency", {**labels, "camera_latency_s": 0.033}, cfg, exchange)


JITTER_S = 0.05
"""Spread of the jittered MPC period, s: ``[1/rate_hz, 1/rate_hz + jitter_s]`` at 10 Hz is
the paper's measured 100-150 ms loop time."""
JITTER_SEEDS = (3, 4, 5)
"""Seeds of the jittered periods (``MpcParams.jitter_seed``)."""


def jitter_cases() -> Iterator[Case]:
    for strategy in CLOSED_LOOP:
        for maneuver in MANEUVERS:
            for seed in JITTER_SEEDS:
                cfg = _with(
                    paper_config(strategy, maneuver),
                    "controller",
                    jitter_s=JITTER_S,
                    jitter_seed=seed,
                )
                labels = {"strategy": strategy, "maneuver": maneuver, "period_s": "0.10-0.15"}
                for exchange in EXCHANGES:
                    yield Case(
                        "jitter",
                        {**labels, "jitter_seed": seed, "exchange": exchange},
                        cfg,
                        exchange,
                    )


def _controller_cases(
    sweep: str, column: str, field: str, values: tuple[float, ...]
) -> Iterator[Case]:
    """Camera 30 Hz and the EKF in both maneuvers and exchange orders, with the
    controller's ``field`` set to each of ``values`` (labelled ``column``)."""
    for strategy in CLOSED_LOOP:
        for maneuver in MANEUVERS:
            for value in values:
                cfg = _with(paper_config(strategy, maneuver), "controller", **{field: value})
                for exchange in EXCHANGES:
                    labels = {"strategy": strategy, "maneuver": maneuver, column: value}
                    yield Case(sweep, {**labels, "exchange": exchange}, cfg, exchange)


def mpc_rate_cases() -> Iterator[Case]:
    return _controller_cases("mpc_rate", "mpc_hz", "rate_hz", MPC_RATES_HZ)


HORIZONS = (5, 8, 10, 12, 15, 20, 30, 40)
"""Prediction horizons N_p of ``horizon``, steps of the design period T_d = 0.1 s."""


def horizon_cases() -> Iterator[Case]:
    return _controller_cases("horizon", "N_p", "N_p", HORIZONS)


def camera_rate_cases() -> Iterator[Case]:
    for rate in CAMERA_RATES_HZ:
        for seed in CAMERA_SEEDS:
            cfg = _with(paper_config("mpc_cam30", "0to30"), "camera", hold_rate_hz=rate, seed=seed)
            labels = {"camera_hz": rate, "camera_seed": seed}
            # the residual says what an aliased frame can carry into the feedback
            yield Case("camera_rate", labels, cfg, loop_figures=True)


def seed_cases() -> Iterator[Case]:
    for imu_seed, cam_seed in SEED_PAIRS:
        for strategy, maneuver, cfg in _paper_cases():
            cfg = _with(_with(cfg, "imu", seed=imu_seed), "camera", seed=cam_seed)
            labels = {"strategy": strategy, "maneuver": maneuver, "imu_seed": imu_seed}
            yield Case("seeds", {**labels, "camera_seed": cam_seed}, cfg)


def target_cases() -> Iterator[Case]:
    for strategy in CLOSED_LOOP:
        for maneuver in MANEUVERS:
            for target in TARGETS_DEG:
                cfg = paper_config(strategy, maneuver, theta_ref=math.radians(target))
                labels = {"strategy": strategy, "maneuver": maneuver, "target_deg": target}
                yield Case("targets", labels, cfg)


RATE_TARGETS_DEG = (10.0, 20.0, 30.0, 33.0, 35.0, 37.0, 40.0)
"""Targets of ``rate_targets``: the acceptance range 10-40 deg, denser where the pitch
mode (6.1-6.6 Hz at 33-40 deg) nears the MPC's 6-7 Hz."""


def _rate_target_grid(sweep: str, command_ramp: int) -> Iterator[Case]:
    for strategy in CLOSED_LOOP:
        for maneuver in MANEUVERS:
            for target in RATE_TARGETS_DEG:
                cfg = paper_config(strategy, maneuver, theta_ref=math.radians(target))
                cfg = _with(cfg, "controller", command_ramp=command_ramp)
                labels = {"strategy": strategy, "maneuver": maneuver, "target_deg": target}
                for rate in MPC_RATES_HZ:
                    case = _with(cfg, "controller", rate_hz=rate)
                    yield Case(sweep, {**labels, "mpc_hz": rate, "jitter_s": 0.0}, case)
                # the paper's loop: the period drawn in 100-150 ms, not held at one rate
                case = _with(
                    cfg, "controller", rate_hz=10.0, jitter_s=JITTER_S, jitter_seed=JITTER_SEEDS[0]
                )
                yield Case(sweep, {**labels, "mpc_hz": 10.0, "jitter_s": JITTER_S}, case)


def rate_target_cases() -> Iterator[Case]:
    return _rate_target_grid("rate_targets", command_ramp=0)


def command_ramp_cases() -> Iterator[Case]:
    """The ``rate_targets`` grid with the command ramped between the MPC's instants."""
    return _rate_target_grid("command_ramp", command_ramp=1)


TORQUE_SCALES = (0.9, 0.95, 0.98, 0.99, 1.0, 1.01, 1.02, 1.03, 1.05, 1.1)
"""The plant's alpha, the controller's copy kept at 1.0."""


def torque_scale_cases() -> Iterator[Case]:
    for strategy in CLOSED_LOOP:
        for maneuver in MANEUVERS:
            for alpha in TORQUE_SCALES:
                cfg = _with(paper_config(strategy, maneuver), "plant", alpha=alpha)
                labels = {"strategy": strategy, "maneuver": maneuver, "plant_alpha": alpha}
                yield Case("torque_scale", labels, cfg)


ACC_OFFSETS_MG = (-50.0, -25.0, 0.0, 25.0, 50.0)
"""Accelerometer zero-g offsets per axis, mg: the ICM-20948's board-level tolerance."""
MG = G * 1e-3
"""m/s2 per mg (standard gravity G per thousand)."""


def acc_offset_cases() -> Iterator[Case]:
    for maneuver in MANEUVERS:
        yield Case(
            "acc_offset",
            {"strategy": "mpc_cam30", "maneuver": maneuver, "offset_x_mg": "", "offset_z_mg": ""},
            paper_config("mpc_cam30", maneuver),
        )
        for ox in ACC_OFFSETS_MG:
            for oz in ACC_OFFSETS_MG:
                cfg = _with(
                    paper_config("mpc_ekf_cam1", maneuver),
                    "imu",
                    acc_offset_x=ox * MG,
                    acc_offset_z=oz * MG,
                )
                labels = {"strategy": "mpc_ekf_cam1", "maneuver": maneuver}
                yield Case("acc_offset", {**labels, "offset_x_mg": ox, "offset_z_mg": oz}, cfg)


Q_THETA_SCALES = (1.0, 10.0, 100.0, 1000.0, 3000.0, 10000.0, 100000.0)
"""Multiples of the design's pitch weight ``MpcParams.Q_theta``: weak to strong feedback."""
CONTACT_DAMPING_RATIOS = (None, 0.005, 0.012)
"""Damping ratio of the 30 deg pitch mode: None keeps the model's ``c_theta`` (0.0015);
0.005 and 0.012 span the upper part of the range for rim rolling on Shore A 18 silicone,
0.012 its top (loss factor 0.05-0.15, Greenwood-Tabor hysteresis; docs/calibration.md,
"Physical model review")."""
FEEDBACK_CUTOFFS_HZ = (1.0, 3.0, 6.0)
"""Natural frequency of the estimate's low-pass (``feedback_cutoff_hz``), Hz: the design's
1 Hz, and wider, so that the feedback acts on fresher estimates (3 Hz: above the 5 Hz
camera's 2.5 Hz Nyquist rate; 6 Hz: above the pitch mode)."""
GAIN_CAMERA_RATES_HZ = (3.0, 5.0, 7.5, 10.0, 15.0, 30.0)
GAIN_CAMERA_SEEDS = (2, 7)


def _contact_damping(cfg: LoopConfig, zeta: float | None) -> LoopConfig:
    """``cfg`` with the plant's and the controller's ``c_theta`` giving the 30 deg pitch
    mode the damping ratio ``zeta``: ``c_theta = 2 zeta I_p w_n`` (None: unchanged)."""
    if zeta is None:
        return cfg
    model = LoopCase.from_loop_config(cfg).pitch_model()
    c = 2.0 * zeta * model.I_p * 2.0 * math.pi * pitch_mode_hz(model, cfg.theta_ref)
    return _with(_with(cfg, "plant", c_theta=c), "controller", c_theta=c)


def feedback_gain_cases() -> Iterator[Case]:
    for zeta in CONTACT_DAMPING_RATIOS:
        base = _contact_damping(paper_config("mpc_cam30", "0to30"), zeta)
        for cutoff, scale in itertools.product(FEEDBACK_CUTOFFS_HZ, Q_THETA_SCALES):
            cfg = _with(base, "controller", Q_theta=scale * base.controller.Q_theta)  # type: ignore[union-attr]
            cfg = _with(cfg, "estimator", feedback_cutoff_hz=cutoff)
            labels = {
                "damping_ratio": "model" if zeta is None else zeta,
                "feedback_cutoff_hz": cutoff,
                "q_theta_scale": scale,
            }
            noise = cfg.camera.noise
            runs = [
                (rate, latency, exchange, noise, seed)
                for seed in GAIN_CAMERA_SEEDS
                for rate, latency, exchange in [
                    *((rate, 0.0, "gauss-seidel") for rate in GAIN_CAMERA_RATES_HZ),
                    (30.0, 0.033, "jacobi"),
                ]
            ]
            # Without the camera's noise the seed draws nothing: one run tells whether
            # the 30 Hz residual is driven by the noise or left by the climb.
            runs.append((30.0, 0.0, "gauss-seidel", 0.0, GAIN_CAMERA_SEEDS[0]))
            for rate, latency, exchange, sigma, seed in runs:
                case = _with(
                    cfg, "camera", hold_rate_hz=rate, latency_s=latency, seed=seed, noise=sigma
                )
                yield Case(
                    "feedback_gain",
                    {
                        **labels,
                        "camera_hz": rate,
                        "camera_latency_s": latency,
                        "camera_noise_deg": round(math.degrees(sigma), 6),
                        "exchange": exchange,
                        "camera_seed": seed,
                    },
                    case,
                    exchange,
                    loop_figures=True,
                )


STRESS_CASES = 200
"""Cases of ``stress``, each a joint draw of every quantity the other sweeps vary alone."""
STRESS_SEED = 2026
"""Seed of the ``stress`` draws: the same table on every run."""
STRESS_TARGETS_DEG = (10.0, 40.0)
"""Range of the drawn targets, deg: the operating points the paper's band must hold at."""
STRESS_LATENCY_S = 0.033
"""Largest drawn camera latency, s: one 30 fps frame (exposure, processing, transfer)."""
STRESS_SUBSTEPS_S = SUBSTEPS_S[:3]
"""Drawn plant sub-steps, s: the ``substep`` sweep's but 0.1 ms, which moves no settling
time there and costs four times the run."""


def stress_cases() -> Iterator[Case]:
    """Camera 30 Hz and the EKF with every robustness quantity drawn at once: target,
    maneuver, exchange order, plant sub-step, camera latency, MPC rate (6-10 Hz held, or
    the period drawn in 100-150 ms) and the IMU's, camera's and period's seeds."""
    rng = np.random.default_rng(STRESS_SEED)
    periods = [(rate, 0.0) for rate in MPC_RATES_HZ] + [(10.0, JITTER_S)]
    for _ in range(STRESS_CASES):
        strategy = CLOSED_LOOP[int(rng.integers(len(CLOSED_LOOP)))]
        maneuver = tuple(MANEUVERS)[int(rng.integers(len(MANEUVERS)))]
        target = round(float(rng.uniform(*STRESS_TARGETS_DEG)), 2)
        exchange = EXCHANGES[int(rng.integers(len(EXCHANGES)))]
        substep = STRESS_SUBSTEPS_S[int(rng.integers(len(STRESS_SUBSTEPS_S)))]
        latency = round(float(rng.uniform(0.0, STRESS_LATENCY_S)), 4)
        rate, jitter = periods[int(rng.integers(len(periods)))]
        jitter_seed, imu_seed, camera_seed = (int(v) for v in rng.integers(0, 10_000, 3))
        cfg = paper_config(strategy, maneuver, theta_ref=math.radians(target))
        cfg = _with(cfg, "plant", substep_s=substep)
        cfg = _with(cfg, "camera", latency_s=latency, seed=camera_seed)
        cfg = _with(cfg, "imu", seed=imu_seed)
        cfg = _with(cfg, "controller", rate_hz=rate, jitter_s=jitter, jitter_seed=jitter_seed)
        pattern = operating_pattern(cfg.controller, cfg.theta_ref)
        labels = {
            "strategy": strategy,
            "maneuver": maneuver,
            "target_deg": target,
            "pattern": "diagonal" if pattern == DIAGONAL else "blend",
            "exchange": exchange,
            "substep_s": substep,
            "camera_latency_s": latency,
            "mpc_hz": rate,
            "jitter_s": jitter,
            "jitter_seed": jitter_seed,
            "imu_seed": imu_seed,
            "camera_seed": camera_seed,
        }
        yield Case("stress", labels, cfg, exchange)


SWEEPS: dict[str, Callable[[], Iterator[Case]]] = {
    "exchange": exchange_cases,
    "substep": substep_cases,
    "latency": latency_cases,
    "jitter": jitter_cases,
    "mpc_rate": mpc_rate_cases,
    "horizon": horizon_cases,
    "camera_rate": camera_rate_cases,
    "seeds": seed_cases,
    "targets": target_cases,
    "rate_targets": rate_target_cases,
    "command_ramp": command_ramp_cases,
    "torque_scale": torque_scale_cases,
    "acc_offset": acc_offset_cases,
    "feedback_gain": feedback_gain_cases,
    "stress": stress_cases,
}
"""Sweep name -> its cases."""


RESIDUAL_WINDOW_S = 5.0
"""The end of the trial over which ``residual_p2p_deg`` is taken, s."""


def columns(name: str) -> list[str]:
    """The header of sweep ``name``'s table, as :func:`_run` makes its rows.

    Parameters
    ----------
    name : str
        A key of :data:`SWEEPS`.
    """
    case = next(SWEEPS[name]())
    figures = ["residual_p2p_deg", "rho_per_sample"] if case.loop_figures else []
    return [*case.labels, "settling_time_s", "overshoot_deg", *figures]


def _run(case: Case) -> dict[str, Any]:
    """One case's row: its labels, settling time (s, or '' if not settled), overshoot;
    with ``loop_figures``, the pitch's peak-to-peak over the trial's last
    :data:`RESIDUAL_WINDOW_S` and the lifted loop's spectral radius per MPC period."""
    result = run_case(case.config, STOP_TIME_S, case.exchange)  # type: ignore[arg-type]
    ts = result.settling_time_s
    row = {
        **case.labels,
        "settling_time_s": "" if ts is None else round(ts, 3),
        "overshoot_deg": round(float(result.metrics["overshoot_deg"]), 3),
    }
    if case.loop_figures:
        t, theta = result.data["time"], np.degrees(result.data["plant.theta"])
        late = theta[t >= STOP_TIME_S - RESIDUAL_WINDOW_S]
        lifted = lifted_loop(LoopCase.from_loop_config(case.config))
        row["residual_p2p_deg"] = round(float(late.max() - late.min()), 3)
        row["rho_per_sample"] = round(lifted.spectral_radius_per_sample, 5)
    return row


def run_sweep(name: str, out: Path, jobs: int = 1) -> Path:
    """Run sweep ``name`` and write ``out/<name>.csv``; returns the file.

    Parameters
    ----------
    name : str
        A key of :data:`SWEEPS`.
    out : Path
        Output folder (created).
    jobs : int
        Worker processes (1: in this process).
    """
    cases = list(SWEEPS[name]())
    if jobs > 1:
        # Spawned, so that they keep no signal handler of this process; they leave
        # Ctrl-C to it and end when it is gone.
        with ProcessPoolExecutor(
            max_workers=jobs,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=init_worker,
            initargs=(None,),
        ) as pool:
            with workers_starting():  # submit starts the workers
                futures = [pool.submit(_run, case) for case in cases]
            try:
                rows = [future.result() for future in futures]
            except BaseException:
                stop_pool(pool)  # interrupted or failed: the running ones are not waited for
                raise
    else:
        rows = [_run(c) for c in cases]
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.csv"
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path
