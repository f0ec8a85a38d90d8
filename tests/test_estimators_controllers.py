"""EKF consistency, camera-only estimate, MPC constraints and the on-off current."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import chi2

from capsule_cosim.components.closed_loop import build_blocks, paper_config, run_closed_loop
from capsule_cosim.components.controllers import MpcController, OnOffController
from capsule_cosim.components.estimators import CameraOnlyEstimator, Ekf
from capsule_cosim.components.parameters import (
    CameraOnlyParams,
    CameraParams,
    EkfParams,
    G,
    ImuParams,
    MpcParams,
    OnOffParams,
    PlantParams,
)
from capsule_cosim.components.sensors import Camera, Imu


def rate(t: float) -> float:
    """Pitch rate of a slow test motion, rad/s, held over each IMU interval."""
    return 0.15 * math.cos(0.5 * t)


def ekf_run(seed: int, t_end: float = 30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # no BLE latency: the estimate at t is compared with the truth at t
    imu_p = ImuParams(seed=seed, gyro_bias0=0.02, latency_s=0.0)
    cam_p = CameraParams(hold_rate_hz=1.0, latency_s=0.0, seed=seed + 1000)
    L = PlantParams().L
    imu, cam = Imu(imu_p), Camera(cam_p)
    ekf = Ekf(
        EkfParams(
            theta0=0.5 + math.radians(2.0) * (seed % 3 - 1),
            sigma_acc=math.hypot(imu_p.acc_noise, 0.005),
            sigma_cam=cam_p.noise,
            # the truth below has no rigid-body acceleration, and the raw estimate is
            # compared with it
            lever_arm_m=0.0,
            feedback_cutoff_hz=0.0,
        )
    )
    h = 0.02
    errs, covs, bias_err = [], [], []
    th = 0.5
    for k in range(round(t_end / h)):
        t = k * h
        # Truth consistent with the filter's process model: theta is linear over each
        # IMU interval (rate held), so the test measures the filter, not Euler's error.
        om = rate(t)
        imu.u.update(omega=om, f_x=G * math.sin(th) - L * om**2, f_z=G * math.cos(th))
        bias_at_sample = imu.bias
        imu.do_step(t, h)
        cam.u["theta"] = th
        cam.do_step(t, h)
        for name in ("gyro", "acc_x", "acc_z"):
            ekf.u[name] = imu.y[name]
        ekf.u["imu_sample"] = imu.y["sample"]
        ekf.u["theta_cam"], ekf.u["frame"] = cam.y["theta_cam"], cam.y["frame"]
        ekf.do_step(t, h)
        x, P = ekf.posterior  # the estimate published for t
        # the sample at t carried the bias before this step's random-walk increment
        e = np.array([x[0, 0] - th, x[1, 0] - bias_at_sample])
        errs.append(e)
        covs.append(P)
        th += om * h
        bias_err.append(e[1])
    return np.array(errs), np.array(covs), np.array(bias_err)


def test_ekf_nees_within_chi_square_band_and_bias_converges() -> None:
    runs = 20
    nees = []
    for seed in range(runs):
        e, P, _ = ekf_run(seed)
        nees.append(np.einsum("ki,kij,kj->k", e, np.linalg.inv(P), e))
    avg = np.mean(nees, axis=0)[250:]  # after the initial transient (5 s)
    lo, hi = chi2.ppf(0.025, 2 * runs) / runs, chi2.ppf(0.975, 2 * runs) / runs
    inside = np.mean((avg >= lo) & (avg <= hi))
    assert inside >= 0.9, f"only {inside:.0%} of the run-averaged NEES inside [{lo:.2f}, {hi:.2f}]"
    _, P, b_err = ekf_run(0, t_end=60.0)
    assert abs(b_err[-1]) < 3 * math.sqrt(P[-1, 1, 1])
    assert abs(b_err[-1]) < 2e-3


def test_ekf_outputs_gyro_minus_bias() -> None:
    ekf = Ekf(EkfParams(feedback_cutoff_hz=0.0))
    ekf.u.update(gyro=0.3, acc_x=0.0, acc_z=G, imu_sample=1.0, theta_cam=0.0, frame=0.0)
    ekf.do_step(0.0, 0.02)
    assert ekf.y["omega_hat"] == pytest.approx(0.3 - ekf.y["bias_hat"], abs=1e-15)
    assert ekf.y["var_theta"] == ekf.posterior[1][0, 0]


def bias_at_rest(gyro: float, limit: float) -> float:
    """Bias estimate after 10 s at rest on the surface with the gyro reading ``gyro``."""
    ekf = Ekf(EkfParams(bias_limit=limit, feedback_cutoff_hz=0.0))
    for k in range(500):
        ekf.u.update(gyro=gyro, acc_x=0.0, acc_z=G, imu_sample=k + 1.0, theta_cam=0.0, frame=1.0)
        ekf.do_step(k * 0.02, 0.02)
    return float(ekf.filter.x[1, 0])


def test_ekf_bias_is_projected_onto_the_gyro_offset_range() -> None:
    # At rest the whole reading is bias: within the limit the filter learns it, beyond
    # it the estimate stops at the limit (a constrained EKF by projection).
    assert bias_at_rest(0.05, 0.1) == pytest.approx(0.05, abs=2e-3)
    assert bias_at_rest(-0.3, 0.1) == -0.1
    assert bias_at_rest(-0.3, 1.0) == pytest.approx(-0.3, abs=1e-2)
    # The data-sheet offset the IMU model draws lies inside the range.
    assert ImuParams().gyro_bias0 < EkfParams().bias_limit


def test_ekf_waits_for_the_first_imu_sample() -> None:
    """Before the BLE link delivers a sample the IMU's outputs are placeholders: the
    filter keeps its initial prior, then corrects with the first sample delivered."""
    p = EkfParams(theta0=math.radians(90.0))
    ekf = Ekf(p)
    ekf.u.update(gyro=0.0, acc_x=0.0, acc_z=G, imu_sample=0.0, theta_cam=0.0, frame=0.0)
    ekf.do_step(0.0, 0.02)
    assert ekf.y["theta_hat"] == p.theta0
    assert ekf.y["var_theta"] == p.var_theta0
    ekf.u.update(acc_x=G, acc_z=0.0, imu_sample=1.0)  # the capsule upright, at rest
    ekf.do_step(0.02, 0.02)
    assert ekf.y["var_theta"] < p.var_theta0


def test_camera_only_velocity_is_the_slope_of_held_samples() -> None:
    est = CameraOnlyEstimator(
        CameraOnlyParams(rate_hz=50.0, window=3, velocity_window_s=0.0, feedback_cutoff_hz=0.0)
    )
    samples = [(0.2, 1.0), (0.4, 2.0), (0.6, 3.0)]  # (time, frame)
    k = 0
    for t_s, frame in samples:
        while k * 0.02 < t_s - 1e-9:
            est.do_step(k * 0.02, 0.02)
            k += 1
        est.u.update(theta_cam=0.1 + 0.5 * t_s, frame=frame)
    est.do_step(k * 0.02, 0.02)
    assert est.y["theta_hat"] == pytest.approx(0.1 + 0.5 * 0.6)
    assert est.y["omega_hat"] == pytest.approx(0.5, rel=1e-9)


def test_camera_only_velocity_differences_the_held_value_over_the_window() -> None:
    """With a 5 Hz hold and a 0.1 s window the rate alternates between 0 and 2x the slope."""
    est = CameraOnlyEstimator(
        CameraOnlyParams(rate_hz=50.0, velocity_window_s=0.1, feedback_cutoff_hz=0.0)
    )
    seen = []
    for k in range(100):  # 2 s at 20 ms
        t = k * 0.02
        m = math.floor(t * 5.0 + 1e-9)  # held sample index of a 5 Hz camera
        est.u.update(theta_cam=0.5 * m / 5.0, frame=float(m + 1))
        est.do_step(t, 0.02)
        if k >= 10 and k % 5 == 0:  # the 10 Hz MPC instants
            seen.append(round(est.y["omega_hat"], 9))
    assert set(seen) == {0.0, 1.0}


def test_onoff_current_puts_the_static_equilibrium_at_the_reference() -> None:
    ctl = OnOffController(OnOffParams())
    ctl.u["theta_ref"] = math.radians(30.0)
    i_on = ctl.compute(1.0)
    m = ctl.model
    assert i_on * m.pattern_tau(math.radians(30.0)) == pytest.approx(
        m.mgL * math.cos(math.radians(30.0)), rel=1e-12
    )


def test_preactuation_schedule() -> None:
    ctl = OnOffController(OnOffParams(preact_current=0.3, preact_duration_s=0.15))
    outs = []
    for k in range(1100):
        ctl.do_step(k * 1e-3, 1e-3)
        outs.append((round((k + 1) * 1e-3, 6), ctl.y["u1"], ctl.y["u2"], ctl.y["u3"]))
    pre = [t for t, u1, u2, u3 in outs if u1 == 0.3 and u3 == 0.3 and u2 == 0.0]
    assert pre[0] == pytest.approx(0.85) and pre[-1] == pytest.approx(0.999)
    assert all(u1 == 0.0 for t, u1, _, _ in outs if t < 0.85 - 1e-9)


def test_mpc_respects_amplitude_and_slew_limits_in_closed_loop() -> None:
    cfg = paper_config("mpc_cam5", "0to30")  # the erratic case exercises the limits most
    blocks = build_blocks(cfg)
    ctl = blocks["controller"]
    assert isinstance(ctl, MpcController)
    commands: list[float] = []
    failed_at: list[float] = []
    original = ctl.compute

    def recording(t: float) -> float:
        theta_hat, before = ctl.u["theta_hat"], ctl.failures
        commands.append(original(t))
        if ctl.failures > before:
            failed_at.append(theta_hat)
        return commands[-1]

    ctl.compute = recording  # type: ignore[method-assign]
    from capsule_cosim.components import closed_loop as cl

    saved = cl.build_blocks
    cl.build_blocks = lambda _cfg: blocks  # type: ignore[assignment]
    try:
        run_closed_loop(cfg, stop_time=10.0)
    finally:
        cl.build_blocks = saved
    u = np.array(commands)
    p = cfg.controller
    assert isinstance(p, MpcParams)
    assert len(u) == round(9.0 * p.rate_hz)  # from t = 1 s to 10 s
    assert np.max(np.abs(u)) <= p.u_max + 1e-9
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], u])))) <= p.du_max + 1e-9
    # Resting on the surface the linearised prediction is badly conditioned and OSQP may
    # stop at its iteration limit; those steps keep the previous command (bounded). No
    # solve fails in flight.
    assert len(failed_at) == ctl.failures
    assert all(th <= p.contact_tol for th in failed_at), failed_at


def test_mpc_lays_a_target_on_the_lower_stop_down_at_the_slew_limit() -> None:
    ctl = MpcController()
    p = ctl.params  # per step: du_max is the slew per 0.1 s
    ctl.u.update(theta_ref=0.0, theta_hat=0.0, omega_hat=0.0)
    ctl.u_prev = 0.46  # the lift-off current flowing
    commands = [ctl.compute(1.0 + 0.1 * k) for k in range(12)]
    expected = [max(0.46 - (k + 1) * p.du_max, 0.0) for k in range(12)]
    assert commands == pytest.approx(expected, abs=1e-12)
    assert ctl.last_status == "rest" and commands[-1] == 0.0
    # A target just above the tolerance is regulated by the QP.
    ctl = MpcController()
    ctl.u.update(theta_ref=p.contact_tol + math.radians(0.5), theta_hat=0.0, omega_hat=0.0)
    ctl.compute(1.0)
    assert ctl.last_status == "solved"


@pytest.mark.parametrize("strategy", ["mpc_cam30", "mpc_ekf_cam1"])
def test_a_target_on_the_lower_stop_rests_there_without_current(strategy: str) -> None:
    # From 90 deg the capsule falls to the stop; held at the lift-off current it would
    # balance between the stop and a few degrees above it (0.1-2.9 deg at 0.47 A).
    cfg = paper_config(strategy, "90to30", theta_ref=0.0)
    run = run_closed_loop(cfg, 20.0)
    last = run["time"] >= 15.0
    assert np.max(np.abs(run["theta"][last])) < math.radians(0.05)
    assert np.max(np.abs(run["u1"][last])) == 0.0
    assert np.max(run["theta"][run["time"] >= 2.0]) < math.radians(2.5)


def test_mpc_failed_solve_returns_bounded_command_and_status() -> None:
    ctl = MpcController(MpcParams(max_iter=1, exact_solve=0))  # OSQP alone, stopped at once
    ctl.u.update(theta_ref=math.radians(30.0), theta_hat=math.radians(10.0), omega_hat=2.0)
    u = ctl.compute(1.0)
    assert ctl.last_status != "solved"
    assert ctl.failures == 1
    assert math.isfinite(u) and abs(u) <= 1.0


def test_controller_refuses_nan_estimate() -> None:
    ctl = MpcController()
    ctl.u["theta_hat"] = float("nan")
    with pytest.raises(ValueError, match="theta_hat"):
        ctl.do_step(1.0, 0.1)


def test_ekf_and_mpc_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match=r"EkfParams\.sigma_acc"):
        EkfParams(sigma_acc=0.0, feedback_cutoff_hz=0.0)
    with pytest.raises(ValueError, match=r"MpcParams\.rate_hz"):
        MpcParams(rate_hz=0.0)
    with pytest.raises(ValueError, match=r"MpcParams\.N_p"):
        dataclasses.replace(MpcParams(), N_p=0)
