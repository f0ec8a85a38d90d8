"""Sensor faults as data, the fault-tolerant EKF and MPC, and the fault scenarios."""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from scipy.stats import chi2

from capsule_cosim.components.controllers import MpcController
from capsule_cosim.components.estimators import STALE_CAMERA, STALE_IMU, CameraOnlyEstimator, Ekf
from capsule_cosim.components.faults import FaultInjector
from capsule_cosim.components.parameters import (
    CameraOnlyParams,
    CameraParams,
    EkfParams,
    G,
    ImuParams,
    MpcParams,
)
from capsule_cosim.components.sensors import Camera, Imu
from capsule_cosim.harness.cli.main import main as cli_main
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.scenarios.faults import (
    CAMERA_GATE,
    FAULT_DURATION,
    FAULT_NAMES,
    FAULT_START,
    fault_figures,
    fault_scenario,
)
from capsule_cosim.harness.scenarios.resolve import resolve
from capsule_cosim.harness.ssp import load_scenario, source_files, write_sources
from capsule_cosim.harness.workspace import SCENARIO_SOURCES

H = 0.02
"""Step of the component-level tests, s (the IMU and EKF period)."""
T0, T1 = 10.0, 15.0
"""Fault window of the component-level tests, s."""


def imu_run(params: ImuParams, n: int = 1500) -> list[tuple[float, float]]:
    """(gyro, sample) after each 20 ms step of an IMU at rest."""
    imu = Imu(params)
    out = []
    for k in range(n):
        imu.u.update(omega=0.0, f_x=0.0, f_z=G)
        imu.do_step(k * H, H)
        out.append((imu.y["gyro"], imu.y["sample"]))
    return out


def camera_run(params: CameraParams, n: int = 16000, h: float = 1e-3) -> dict[int, tuple]:
    """frame -> (time, theta_cam) of the held samples seen by a 1 ms consumer (pitch 0.5 rad)."""
    cam = Camera(params)
    out: dict[int, tuple[float, float]] = {}
    for k in range(n):
        cam.u["theta"] = 0.5
        cam.do_step(k * h, h)
        out.setdefault(int(cam.y["frame"]), ((k + 1) * h, cam.y["theta_cam"]))
    return out


def test_fault_parameters_off_leave_the_sensors_unchanged() -> None:
    window = {"fault_start_s": 2.0, "fault_duration_s": 10.0, "fault_seed": 99}
    assert imu_run(ImuParams(**window)) == imu_run(ImuParams())
    assert camera_run(CameraParams(**window)) == camera_run(CameraParams())


def test_imu_dropout_loses_samples_in_the_window_only_and_keeps_the_noise() -> None:
    nominal = imu_run(ImuParams())
    lossy = imu_run(ImuParams(dropout_prob=0.2, fault_start_s=T0, fault_duration_s=T1 - T0))
    counts = np.diff([s for _, s in lossy], prepend=0.0)
    # after step k the sample of (k - 1) H has been delivered (20 ms latency)
    taken = (np.arange(len(lossy)) - 1) * H
    inside = (taken >= T0 - 1e-9) & (taken < T1 - 1e-9)
    assert np.all(counts[~inside & (taken >= 0.0)] == 1.0)
    lost = np.mean(counts[inside] == 0.0)
    assert 0.12 < lost < 0.28, f"{lost:.0%} lost of the window's samples, expected 20 %"
    # every delivered sample is one of the fault-free run (the noise stream is unchanged)
    assert {g for g, _ in lossy} <= {g for g, _ in nominal}


def test_imu_and_camera_faults_draw_independently_by_default() -> None:
    """Faults on both sensors at their default seeds are not the same draws."""
    imu = FaultInjector(ImuParams(dropout_prob=0.5))
    camera = FaultInjector(CameraParams(dropout_prob=0.5))
    instants = np.arange(40) * 0.1
    imu_lost = [imu.lost(t) for t in instants]
    camera_lost = [camera.lost(t) for t in instants]
    assert imu_lost != camera_lost
    assert 5 < sum(imu_lost) < 35 and 5 < sum(camera_lost) < 35


def test_camera_latency_jitter_delays_held_samples_in_order() -> None:
    p = CameraParams(latency_jitter_s=0.1, fault_start_s=T0, fault_duration_s=T1 - T0)
    nominal, jittered = camera_run(CameraParams()), camera_run(p)
    assert max(jittered) == max(nominal)  # none lost
    seen = sorted(set(jittered) & set(nominal))
    assert all(jittered[m][1] == nominal[m][1] for m in seen)
    times = np.array([nominal[m][0] for m in seen])
    arrivals = np.array([jittered[m][0] for m in seen])
    delays = arrivals - times
    assert np.all(np.diff(arrivals) >= 0.0)  # in order
    assert np.all(delays[times < T0] == 0.0)
    assert np.all((delays >= -1e-9) & (delays <= 0.1 + 2e-3))
    assert delays[(times > T0) & (times < T1)].max() > 0.07


def test_camera_noise_burst_scales_the_noise_in_the_window() -> None:
    p = CameraParams(burst_scale=10.0, fault_start_s=T0, fault_duration_s=T1 - T0)
    nominal, burst = camera_run(CameraParams()), camera_run(p)
    assert all(burst[m] == nominal[m] for m in nominal if nominal[m][0] < T0)
    during = np.array([v for t, v in burst.values() if T0 + 0.01 < t < T1])
    expected = math.hypot(1.0, 10.0) * p.noise
    assert 0.8 * expected < float(np.std(during)) < 1.2 * expected


def test_fault_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match=r"ImuParams\.dropout_prob = 1\.5 .* out of range"):
        ImuParams(dropout_prob=1.5)
    with pytest.raises(ValueError, match=r"CameraParams\.latency_jitter_s"):
        CameraParams(latency_jitter_s=-0.1)
    with pytest.raises(ValueError, match=r"EkfParams\.imu_timeout_s"):
        EkfParams(imu_timeout_s=0.0)


def feed(ekf: Ekf, t: float, **values: float) -> None:
    ekf.u.update(values)
    ekf.do_step(t, H)


def test_ekf_coasts_on_a_stale_imu_and_recovers() -> None:
    p = EkfParams(feedback_cutoff_hz=0.0, theta0=0.5)
    ekf = Ekf(p)
    rest = {"gyro": 0.3, "acc_x": G * math.sin(0.5), "acc_z": G * math.cos(0.5)}
    for k in range(50):
        feed(ekf, k * H, imu_sample=k + 1.0, theta_cam=0.5, frame=1.0, **rest)
    assert ekf.y["stale"] == 0 and ekf.y["age"] == 0.0
    variances, thetas = [], []
    for k in range(50, 100):  # the counter stops: a frozen IMU still reading 0.3 rad/s
        feed(ekf, k * H, imu_sample=50.0, theta_cam=0.5, frame=1.0, **rest)
        variances.append(ekf.y["var_theta"])
        thetas.append(ekf.y["theta_hat"])
    assert ekf.y["stale"] == STALE_IMU
    assert ekf.y["age"] == pytest.approx(50 * H)
    assert ekf.y["omega_hat"] == 0.0
    # coasting from 0.1 s on does not integrate the frozen rate (0.3 rad/s - b_g)
    assert thetas[-1] == thetas[6]
    assert abs(0.3 - ekf.y["bias_hat"]) * 0.8 > math.radians(1.0)
    steps = np.diff(variances[10:])
    assert np.allclose(steps, p.coast_noise**2 * H, rtol=1e-6)
    feed(ekf, 100 * H, imu_sample=51.0, theta_cam=0.5, frame=1.0, **rest)
    assert ekf.y["stale"] == 0 and ekf.y["age"] == 0.0


def test_ekf_rides_through_a_lost_sample_without_fusing_it_twice() -> None:
    ekf = Ekf(EkfParams(feedback_cutoff_hz=0.0))
    rest = {"gyro": 0.0, "acc_x": 0.0, "acc_z": G, "theta_cam": 0.0, "frame": 0.0}
    feed(ekf, 0.0, imu_sample=1.0, **rest)
    with mock.patch.object(ekf.filter, "update", wraps=ekf.filter.update) as update:
        feed(ekf, H, imu_sample=1.0, **rest)  # the second sample was lost
        assert update.call_count == 0 and ekf.y["stale"] == 0
        assert ekf.y["age"] == pytest.approx(H)
        feed(ekf, 2 * H, imu_sample=2.0, **rest)
        assert update.call_count == 1


def test_ekf_reports_a_stale_camera() -> None:
    p = EkfParams(camera_timeout_s=0.5)
    ekf = Ekf(p)
    rest = {"gyro": 0.0, "acc_x": 0.0, "acc_z": G, "theta_cam": 0.0}
    for k in range(25):
        feed(ekf, k * H, imu_sample=k + 1.0, frame=1.0, **rest)
    assert ekf.y["stale"] == 0
    feed(ekf, 26 * H, imu_sample=27.0, frame=1.0, **rest)
    assert ekf.y["stale"] == STALE_CAMERA
    feed(ekf, 27 * H, imu_sample=28.0, frame=2.0, **rest)
    assert ekf.y["stale"] == 0


def outlier_jump(gate: float) -> tuple[float, int]:
    """Change of theta_hat (rad) on a 10 deg camera outlier at rest, and the frames gated."""
    ekf = Ekf(EkfParams(camera_gate=gate, feedback_cutoff_hz=0.0))
    rest = {"gyro": 0.0, "acc_x": 0.0, "acc_z": G}
    for k in range(100):
        feed(ekf, k * H, imu_sample=k + 1.0, theta_cam=0.0, frame=1.0 + k // 10, **rest)
    before = ekf.y["theta_hat"]
    feed(ekf, 100 * H, imu_sample=101.0, theta_cam=math.radians(10.0), frame=20.0, **rest)
    return abs(ekf.y["theta_hat"] - before), ekf.frames_gated


def test_ekf_gates_a_camera_outlier_by_its_innovation() -> None:
    jump, gated = outlier_jump(CAMERA_GATE)
    assert gated == 1 and jump < math.radians(0.1)
    jump, gated = outlier_jump(0.0)  # the default: every frame is fused
    assert gated == 0 and jump > math.radians(2.0)


def rate(t: float) -> float:
    """Pitch rate of a slow test motion, rad/s."""
    return 0.15 * math.cos(0.5 * t)


def ekf_fault_run(seed: int, fault: str, t_end: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Errors and covariances of the raw EKF estimate against a synthetic truth under a fault.

    The accelerometer is as weak as the loop's filter assumes (0.5 m/s^2), so the camera
    matters. The truth moves slowly; while the IMU is frozen it performs the coasting
    model's random walk (``coast_noise``), the motion the filter must account for blind.
    """
    window = {"fault_start_s": T0, "fault_duration_s": T1 - T0, "fault_seed": seed + 500}
    imu_faults = {"dropout_prob": 0.2, **window} if fault == "imu_loss" else {}
    cam_faults = {"burst_scale": 10.0, **window} if fault == "camera_burst" else {}
    imu_p = ImuParams(seed=seed, gyro_bias0=0.02, latency_s=0.0, acc_noise=0.5, **imu_faults)
    cam_p = CameraParams(hold_rate_hz=1.0, latency_s=0.0, seed=seed + 1000, **cam_faults)
    p = EkfParams(
        theta0=0.5,
        sigma_acc=imu_p.acc_noise,
        sigma_cam=cam_p.noise,
        lever_arm_m=0.0,  # the truth has no rigid-body acceleration
        feedback_cutoff_hz=0.0,  # the raw estimate is compared with the truth
        camera_gate=CAMERA_GATE,
    )
    imu, cam, ekf = Imu(imu_p), Camera(cam_p), Ekf(p)
    walk = np.random.default_rng(seed + 2000)
    th = 0.5
    held: dict[str, dict[str, float]] = {}
    errs, covs = [], []
    for k in range(round(t_end / H)):
        t = k * H
        outage = T0 <= t < T1
        if fault == "imu_freeze" and outage:
            om = p.coast_noise * float(walk.standard_normal()) / math.sqrt(H)
        else:
            om = rate(t)
        imu.u.update(omega=om, f_x=G * math.sin(th), f_z=G * math.cos(th))
        bias_at_sample = imu.bias
        imu.do_step(t, H)
        cam.u["theta"] = th
        cam.do_step(t, H)
        iy, cy = dict(imu.y), dict(cam.y)
        if outage and fault in ("imu_freeze", "camera_freeze"):  # an override freezes them
            sensor = "imu" if fault == "imu_freeze" else "camera"
            frozen = held.setdefault(sensor, iy if sensor == "imu" else cy)
            iy, cy = (frozen, cy) if sensor == "imu" else (iy, frozen)
        feed(
            ekf,
            t,
            gyro=iy["gyro"],
            acc_x=iy["acc_x"],
            acc_z=iy["acc_z"],
            imu_sample=iy["sample"],
            theta_cam=cy["theta_cam"],
            frame=cy["frame"],
        )
        x, P = ekf.posterior
        errs.append([x[0, 0] - th, x[1, 0] - bias_at_sample])
        covs.append(P)
        th += om * H
    return np.array(errs), np.array(covs)


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["imu_freeze", "camera_freeze", "imu_loss", "camera_burst"])
def test_ekf_variance_stays_consistent_under_faults(fault: str) -> None:
    runs = 50  # the run average of slowly varying errors needs many runs to settle
    nees = []
    for seed in range(runs):
        e, P = ekf_fault_run(seed, fault)
        nees.append(np.einsum("ki,kij,kj->k", e, np.linalg.inv(P), e))
    avg = np.mean(nees, axis=0)
    t = np.arange(avg.size) * H
    lo, hi = chi2.ppf(0.025, 2 * runs) / runs, chi2.ppf(0.975, 2 * runs) / runs
    for a, b in ((5.0, T0), (T0, T1), (T1, 25.0)):  # before, during and after the fault
        m = (t >= a) & (t < b)
        inside = np.mean((avg[m] >= lo) & (avg[m] <= hi))
        assert inside >= 0.9, f"[{a}, {b}) s: {inside:.0%} of the NEES inside [{lo:.2f}, {hi:.2f}]"


def test_camera_only_variance_grows_once_the_camera_is_stale() -> None:
    p = CameraOnlyParams()
    est = CameraOnlyEstimator(p)
    for k in range(25):  # a new frame at every poll, then the counter stops at 0.48 s
        est.u.update(theta_cam=0.5, frame=k + 1.0)
        est.do_step(k * H, H)
    assert est.y["var_theta"] == p.sigma_cam**2
    for k in range(25, 75):
        est.do_step(k * H, H)
    age = 74 * H - 24 * H
    assert est.stale
    assert est.y["var_theta"] == pytest.approx(p.sigma_cam**2 + p.coast_noise**2 * age)
    est.u["frame"] = 99.0
    est.do_step(75 * H, H)
    assert not est.stale and est.y["var_theta"] == p.sigma_cam**2


def mpc_at_rest(params: MpcParams) -> MpcController:
    ctl = MpcController(params)
    ctl.u.update(theta_hat=math.radians(30.0), omega_hat=0.0)
    return ctl


def test_mpc_holds_the_reference_current_while_the_estimate_is_unfit_then_resumes() -> None:
    p = MpcParams(ref_rate=0.0, disturbance_time_s=0.0)
    ctl = mpc_at_rest(p)
    hold = ctl._hold_current(math.radians(30.0))
    ctl.u_prev = hold + 0.2  # the command in force is off the holding current
    ctl.u["var_theta"] = 2 * p.fallback_var
    cmds = [ctl.compute(k * 0.1) for k in range(6)]
    assert ctl.holding and ctl.holds == 1 and ctl.last_status == "hold"
    assert np.allclose(np.diff(cmds)[:3], -p.du_max)  # slew-limited towards it
    assert cmds[-1] == pytest.approx(hold, abs=1e-12)
    ctl.u["var_theta"], ctl.u["age"] = 0.0, 2 * p.fallback_age_s
    ctl.compute(0.6)
    assert ctl.holding  # the age alone keeps it holding
    ctl.u["age"] = 0.0
    t, solves = 0.7, ctl.solves
    while ctl.holding:
        ctl.compute(t)
        t += 0.1
    assert t - 0.7 == pytest.approx(p.recover_s + 0.1)
    assert ctl.solves == solves + 1 and ctl.holds == 1


def test_mpc_never_holds_with_the_health_inputs_unconnected() -> None:
    ctl = mpc_at_rest(MpcParams())
    for k in range(20):
        ctl.compute(1.0 + 0.1 * k)
    assert ctl.holds == 0 and ctl.solves == 20


@pytest.mark.parametrize("name", FAULT_NAMES)
def test_committed_fault_sources_equal_generated(name: str) -> None:
    """After a change: ``capsule-cosim build --regenerate-sources``."""
    files = source_files(fault_scenario(name))
    folder = SCENARIO_SOURCES / name
    on_disk = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
    assert on_disk == set(files)
    for member, data in files.items():
        assert (folder / member).read_bytes() == data, f"{name}/{member} is stale"


def test_fault_scenarios_carry_their_faults_as_data() -> None:
    freeze = fault_scenario("fault_imu_freeze_ekf")
    events = {(e.time, e.action, e.variable) for e in freeze.events}
    end = FAULT_START + FAULT_DURATION
    assert (FAULT_START, "override", "imu.sample") in events
    assert (end, "release", "imu.gyro") in events
    health = {(c.start_connector, c.end_element) for c in freeze.connections}
    assert {("var_theta", "controller"), ("age", "controller")} <= health
    loss = fault_scenario("fault_imu_loss_ekf")
    assert loss.events == ()
    imu = loss.component("imu")
    assert imu.parameter("dropout_prob") == 0.2
    assert imu.parameter("fault_start_s") == float(FAULT_START)
    assert loss.component("estimator").parameter("camera_gate") == CAMERA_GATE
    cam30 = fault_scenario("fault_camera_freeze_cam30")
    assert ("age", "controller") not in {
        (c.start_connector, c.end_element) for c in cam30.connections
    }


def test_fault_names_resolve_and_unknown_names_list_them() -> None:
    assert resolve("fault_camera_freeze_ekf", "inprocess").name == "fault_camera_freeze_ekf"
    with pytest.raises(UserError, match="fault_imu_freeze_ekf"):
        resolve("fault_nothing", "inprocess")


def run_fault(name: str, folder: Path) -> dict[str, np.ndarray]:
    write_sources(fault_scenario(name), folder)
    loaded = load_scenario(folder, backend="inprocess")
    try:
        result = run_loaded(loaded, "inprocess", stop_time=Fraction(20))
    finally:
        loaded.cleanup()
    assert result.error is None
    return result.data


@pytest.mark.slow
@pytest.mark.parametrize("name", FAULT_NAMES)
def test_fault_scenario_stays_in_band_and_recovers(name: str, tmp_path: Path) -> None:
    data = run_fault(name, tmp_path / name)
    fig = fault_figures(data["time"], data["plant.theta"], math.radians(30.0), 1.0)
    assert fig.settled_s is not None and fig.settled_s < float(FAULT_START)
    assert fig.max_deviation_deg <= 5.0, fig
    assert fig.recovery_s <= 3.0, fig


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="known deviation: the published theta_hat passes the notch and low-pass, whose "
    "lag var_theta (the EKF posterior's) does not include: 94 % of the samples within "
    "3 sigma instead of 95 %",
)
def test_frozen_imu_is_coasted_through_and_the_mpc_holds(tmp_path: Path) -> None:
    data = run_fault("fault_imu_freeze_ekf", tmp_path / "f")
    t, stale = data["time"], data["estimator.stale"].astype(int)
    during = (t > float(FAULT_START) + 0.2) & (t < float(FAULT_START + FAULT_DURATION))
    assert np.all(stale[during] & STALE_IMU)
    assert not np.any(stale[t > float(FAULT_START + FAULT_DURATION) + 0.1] & STALE_IMU)
    # the coasting estimate stays close to the truth, and its variance says how close
    err = np.degrees(np.abs(data["estimator.theta_hat"] - data["plant.theta"]))[during]
    assert err.max() < 2.0
    sigma = np.degrees(np.sqrt(data["estimator.var_theta"][during]))
    assert np.mean(err < 3 * sigma) > 0.95


@pytest.mark.slow
def test_cli_runs_a_fault_scenario_by_name(tmp_path: Path) -> None:
    out = tmp_path / "run"
    code = cli_main(
        [
            "run",
            "fault_camera_freeze_cam30",
            "--backend",
            "inprocess",
            "--no-plot",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    assert (out / "results.csv").is_file() and (out / "metrics.json").is_file()


def test_fault_figures_measure_recovery() -> None:
    t = np.arange(0, 20.001, 0.001)
    ref = math.radians(30.0)
    theta = np.full_like(t, ref)
    theta[t < 3.0] = 0.0
    theta[(t >= 12.0) & (t < 14.5)] = ref + math.radians(4.0)
    fig = fault_figures(t, theta, ref, 1.0)
    assert fig.settled_s == pytest.approx(3.0)
    assert fig.max_deviation_deg == pytest.approx(4.0)
    assert fig.recovery_s == pytest.approx(1.5)
    assert fig.accepted
    theta[t >= 17.0] = ref + math.radians(3.0)
    assert not fault_figures(t, theta, ref, 1.0).accepted
