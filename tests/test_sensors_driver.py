"""Driver, IMU and camera against closed forms."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from capsule_cosim.components.driver import CurrentDriver
from capsule_cosim.components.parameters import CameraParams, DriverParams, G, ImuParams
from capsule_cosim.components.sensors import Camera, Imu


def step_driver(drv: CurrentDriver, cmd: float, t_end: float, h: float = 1e-3) -> np.ndarray:
    for k in range(1, 5):
        drv.u[f"u{k}"] = cmd
    out = []
    for k in range(round(t_end / h)):
        drv.do_step(k * h, h)
        out.append(drv.y["i1"])
    return np.array(out)


def test_first_order_driver_time_constant() -> None:
    p = DriverParams(tau_c=0.03)
    i = step_driver(CurrentDriver(p), 0.5, 0.2)
    k_tau = round(p.tau_c / 1e-3) - 1  # sample at t = tau_c
    assert i[k_tau] == pytest.approx(0.5 * (1 - math.exp(-1)), rel=1e-9)


def test_driver_never_exceeds_the_current_limit() -> None:
    for model in (0, 1):
        i = step_driver(CurrentDriver(DriverParams(model=model)), 5.0, 0.5)
        assert np.max(i) <= 1.0 + 1e-12
        assert i[-1] == pytest.approx(1.0, abs=1e-3)
        i = step_driver(CurrentDriver(DriverParams(model=model)), -5.0, 0.5)
        assert np.min(i) >= -1.0 - 1e-12


def test_rl_driver_tracks_with_tau_c_and_saturates_the_supply() -> None:
    p = DriverParams(model=1, tau_c=0.03)
    small = step_driver(CurrentDriver(p), 0.1, 0.3)
    # unsaturated: the PI loop with K_p = L/tau_c, K_i = R/tau_c is first order with tau_c
    assert small[29] == pytest.approx(0.1 * (1 - math.exp(-1)), rel=0.02)
    # with tau_c = 10 ms the loop asks K_p = 18 V/A: a 1 A step needs 18 V > 9 V supply,
    # so the current slews at most at supply_v / L and lags the first-order response
    fast = DriverParams(model=1, tau_c=0.01)
    big = step_driver(CurrentDriver(fast), 1.0, 0.3)
    assert big[9] < 1.0 * (1 - math.exp(-1)) - 0.1
    slope_max = fast.supply_v / fast.coil_l  # A/s at i = 0
    assert big[0] <= slope_max * 1e-3 * 1.01


def test_imu_at_rest_reads_gravity_projection() -> None:
    theta = math.radians(30.0)
    imu = Imu(ImuParams(seed=7))
    imu.u.update(omega=0.0, f_x=G * math.sin(theta), f_z=G * math.cos(theta))
    ax, az = [], []
    for k in range(5000):
        imu.do_step(k * 0.02, 0.02)
        if imu.y["sample"] > 0:  # placeholders until the first sample is delivered
            ax.append(imu.y["acc_x"])
            az.append(imu.y["acc_z"])
    sem = ImuParams().acc_noise / math.sqrt(5000)
    assert np.mean(ax) == pytest.approx(G * math.sin(theta), abs=4 * sem)
    assert np.mean(az) == pytest.approx(G * math.cos(theta), abs=4 * sem)
    assert np.std(ax) == pytest.approx(ImuParams().acc_noise, rel=0.05)


def test_imu_zero_g_offsets_add_to_each_axis_and_nothing_else() -> None:
    """With the offsets (50 mg, -25 mg) every accelerometer sample is the offset-free
    sample of the same seed plus the offset; the gyro is unchanged."""
    theta = math.radians(30.0)
    plain, offset = (
        Imu(ImuParams(seed=3)),
        Imu(ImuParams(seed=3, acc_offset_x=0.4905, acc_offset_z=-0.24525)),
    )
    for imu in (plain, offset):
        imu.u.update(omega=0.1, f_x=G * math.sin(theta), f_z=G * math.cos(theta))
    plain.do_step(0.0, 0.02)
    offset.do_step(0.0, 0.02)
    assert plain.y["sample"] == offset.y["sample"] == 0  # the first sample is due at 20 ms
    for k in range(1, 200):
        plain.do_step(k * 0.02, 0.02)
        offset.do_step(k * 0.02, 0.02)
        assert offset.y["gyro"] == plain.y["gyro"]
        assert plain.y["sample"] == offset.y["sample"] == k
        assert offset.y["acc_x"] - plain.y["acc_x"] == pytest.approx(0.4905, abs=1e-12)
        assert offset.y["acc_z"] - plain.y["acc_z"] == pytest.approx(-0.24525, abs=1e-12)


@pytest.mark.parametrize("latency", [0.0, 0.02, 0.013, 0.045])
def test_imu_delivers_each_sample_after_its_latency(latency: float) -> None:
    """Sample k (taken at k/50 s, gyro = omega(k/50)) is delivered by the step that
    starts at the first 1 ms point at or after k/50 + latency, and ``sample`` counts the
    deliveries."""
    imu = Imu(ImuParams(latency_s=latency, gyro_noise=0.0, gyro_bias0=0.0, gyro_bias_walk=0.0))
    h = 1e-3
    seen: list[tuple[float, float, float]] = []
    for k in range(1000):
        t = k * h
        imu.u.update(omega=t, f_x=0.0, f_z=G)  # gyro reads the acquisition time
        imu.do_step(t, h)
        if imu.y["sample"] != (seen[-1][1] if seen else 0.0):
            seen.append((t, imu.y["sample"], imu.y["gyro"]))
    assert [s[1] for s in seen] == [float(n + 1) for n in range(len(seen))]
    for n, (t_pub, _, gyro) in enumerate(seen):
        t_k = n / 50.0
        assert gyro == pytest.approx(t_k, abs=1e-12)
        assert t_pub == pytest.approx(math.ceil((t_k + latency) / h - 1e-9) * h, abs=1e-12)
    # due by the start of the last step, t = 0.999 s
    assert len(seen) == math.floor((0.999 - latency) * 50.0 + 1e-9) + 1


def test_gyro_bias_drift_matches_random_walk_variance() -> None:
    p = ImuParams(gyro_noise=0.0, gyro_bias0=0.0, gyro_bias_walk=1e-3)
    finals = []
    for seed in range(300):
        imu = Imu(ImuParams(**{**p.__dict__, "seed": seed}))
        for k in range(250):  # 5 s at 50 Hz
            imu.do_step(k * 0.02, 0.02)
        finals.append(imu.y["gyro"])
    # y_g(t_k) = b(t_k); after k = 249 increments, var = sigma_w^2 * 249 * dt
    expected = p.gyro_bias_walk**2 * 249 * 0.02
    var = np.var(finals, ddof=1)
    # 300 samples: the sample variance has a relative standard error sqrt(2/299) = 8 %
    assert var == pytest.approx(expected, rel=0.25)


def test_imu_is_deterministic_for_a_seed() -> None:
    def trace(seed: int) -> list[float]:
        imu = Imu(ImuParams(seed=seed))
        out = []
        for k in range(50):
            imu.do_step(k * 0.02, 0.02)
            out.append(imu.y["gyro"])
        return out

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)


@pytest.mark.parametrize(("hold", "latency"), [(30.0, 0.0), (5.0, 0.033), (1.0, 0.05), (7.0, 0.01)])
def test_camera_samples_at_the_hold_rate_with_latency(hold: float, latency: float) -> None:
    cam = Camera(CameraParams(hold_rate_hz=hold, latency_s=latency, noise=0.0))
    h = 1e-3
    changes = []
    for k in range(3000):
        t = k * h
        cam.u["theta"] = t  # a ramp: the value tells the acquisition instant
        cam.do_step(t, h)
        if cam.y["frame"] != (changes[-1][1] if changes else 0.0):
            changes.append((t, cam.y["frame"], cam.y["theta_cam"]))
    for t_pub, frame, value in changes:
        m = int(frame) - 1
        hold_instant = m / hold
        # the held frame is the latest 30 fps acquisition at or before the hold instant
        acquired = math.floor(hold_instant * 30.0 + 1e-9) / 30.0
        assert value == pytest.approx(math.floor(acquired / h + 1e-9) * h, abs=1e-12)
        # delivered by the step that starts at the first communication point at or
        # after hold instant + latency
        expected = math.ceil((hold_instant + latency) / h - 1e-9) * h
        assert t_pub == pytest.approx(expected, abs=1e-9)
    # due by the start of the last step, t = 2.999 s
    assert len(changes) == math.floor((2.999 - latency) * hold + 1e-9) + 1


def test_camera_frame_counter_changes_only_on_new_samples() -> None:
    cam = Camera(CameraParams(hold_rate_hz=1.0, latency_s=0.05))
    frames = []
    for k in range(2500):
        cam.u["theta"] = 0.3
        cam.do_step(k * 1e-3, 1e-3)
        frames.append(cam.y["frame"])
    assert sorted(set(frames)) == [0.0, 1.0, 2.0, 3.0]
    assert np.all(np.diff(frames) >= 0)


def test_sampled_blocks_give_the_same_samples_at_any_communication_step() -> None:
    def run(h: float) -> list[tuple[float, float]]:
        cam = Camera(CameraParams(hold_rate_hz=5.0, latency_s=0.0, noise=0.01, seed=5))
        seen = []
        n = round(2.0 / h)
        for k in range(n):
            t = k * h
            cam.u["theta"] = round(t, 9)
            cam.do_step(t, h)
            seen.append((cam.y["frame"], cam.y["theta_cam"]))
        return sorted(set(seen))

    assert run(1e-3) == run(0.2)


@pytest.mark.parametrize(
    ("factory", "needle"),
    [
        (lambda: DriverParams(tau_c=0.0), "DriverParams.tau_c"),
        (lambda: ImuParams(rate_hz=-50.0), "ImuParams.rate_hz"),
        (lambda: CameraParams(hold_rate_hz=0.0), "CameraParams.hold_rate_hz"),
        (lambda: ImuParams(gyro_noise=float("inf")), "ImuParams.gyro_noise"),
    ],
)
def test_bad_sensor_parameters_are_refused(factory, needle: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=needle):
        factory()


@pytest.mark.parametrize(
    "t, h, value, message",
    [
        (0.0, 1e-3, math.nan, "input u2 = nan at t = 0.000000 s is not finite"),
        (0.5, 1e-3, -math.inf, "input u2 = -inf at t = 0.500000 s is not finite"),
        (math.nan, 1e-3, 0.1, "invalid step t = nan s"),
        (0.0, math.inf, 0.1, "invalid step t = 0.0 s, h = inf s"),
        (0.0, 0.0, 0.1, "invalid step t = 0.0 s, h = 0.0 s"),
        (0.0, -1e-3, 0.1, "invalid step"),
    ],
)
def test_a_block_refuses_a_bad_step_or_input_by_name(
    t: float, h: float, value: float, message: str
) -> None:
    driver = CurrentDriver()
    driver.u["u2"] = value
    with pytest.raises(ValueError, match=re.escape(message)):
        driver.do_step(t, h)


def test_finite_inputs_whose_sum_overflows_are_accepted() -> None:
    driver = CurrentDriver()
    driver.u.update(u1=1e308, u2=1e308, u3=-1e308, u4=1e308)  # the sum is inf, each finite
    driver.do_step(0.0, 1e-3)
    assert driver.y["i1"] == pytest.approx(
        driver.params.i_max * (1.0 - math.exp(-1e-3 / driver.params.tau_c))
    )


@pytest.mark.parametrize("rate", [1.0, 7.5, 30.0, 1000.0])
def test_a_clock_is_pending_exactly_when_it_has_instants_due(rate: float) -> None:
    from capsule_cosim.components.base import SampleClock

    clock, rng, t = SampleClock(rate), np.random.default_rng(int(rate)), 0.0
    seen = 0
    for _ in range(400):
        h = float(rng.choice([1e-3, 0.02, 0.1, 1.0 / rate]))
        pending = clock.pending(t, h)
        due = list(clock.due(t, h))
        assert pending == bool(due)
        seen += len(due)
        t += h
    assert seen > 0


def test_delivery_is_due_exactly_when_deliver_yields() -> None:
    from collections import deque

    from capsule_cosim.components.base import deliver, delivery_due

    pipeline = deque([(0.010, "a"), (0.033, "b")])
    assert not delivery_due(deque(), 1.0)
    for t, expected in ((0.005, []), (0.010, ["a"]), (0.020, []), (0.040, ["b"])):
        assert delivery_due(pipeline, t) == bool(expected)
        assert list(deliver(pipeline, t)) == expected
