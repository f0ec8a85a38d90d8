"""Pitch estimators for the estimator slot: the EKF (paper III-C) and camera-only (cases B, C).

Both have the same interface: inputs ``gyro, acc_x, acc_z, imu_sample, theta_cam,
frame``; outputs ``theta_hat, omega_hat, bias_hat, var_theta``. Both tell a stale
sensor from its sample counter and say so through ``var_theta``; the EKF also
publishes the age of its IMU data and which sensors are stale (``age``, ``stale``).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .base import TIME_EPS, Block, Port, SampleClock
from .filters import FeedbackFilter, FilteredEstimate
from .parameters import CameraOnlyParams, EkfParams, G

ESTIMATOR_INPUTS = (
    Port("gyro", "rad/s", "gyro pitch-rate measurement y_g"),
    Port("acc_x", "m/s2", "accelerometer, body axis"),
    Port("acc_z", "m/s2", "accelerometer, normal to the body axis", G),
    Port("imu_sample", "1", "IMU delivered-sample counter", kind="Integer"),
    Port("theta_cam", "rad", "held camera pitch measurement", display_unit="deg"),
    Port("frame", "1", "camera held-sample counter", kind="Integer"),
)
ESTIMATOR_OUTPUTS = (
    Port("theta_hat", "rad", "pitch estimate", display_unit="deg"),
    Port("omega_hat", "rad/s", "pitch-rate estimate"),
    Port("bias_hat", "rad/s", "gyro bias estimate"),
    Port("var_theta", "rad2", "variance of the pitch estimate"),
)
EKF_HEALTH_OUTPUTS = (
    Port("age", "s", "time since the last fresh IMU sample (0 while the IMU delivers)"),
    Port("stale", "1", "stale sensors: 1 the IMU (coasting), 2 the camera, 3 both", kind="Integer"),
)
STALE_IMU, STALE_CAMERA = 1, 2
"""Bits of the EKF's ``stale`` output."""


def accel_model(
    x: np.ndarray, gyro: float = 0.0, omega_dot: float = 0.0, lever: float = 0.0
) -> np.ndarray:
    """Specific force at the IMU, m/s^2, shape (2, 1).

    ``h_a = [g sin(theta) - L omega^2, g cos(theta) + L omega']`` with
    ``omega = y_g - b_g``: the gravity projection of paper III-C plus the rigid-body
    acceleration of the IMU at the lever arm L from the contact, whose centripetal and
    tangential parts follow from the gyro (``lever = 0``: gravity only).
    """
    th = float(x[0, 0])
    omega = gyro - float(x[1, 0])
    return np.array(
        [[G * math.sin(th) - lever * omega * omega], [G * math.cos(th) + lever * omega_dot]]
    )


def accel_jacobian(
    x: np.ndarray, gyro: float = 0.0, omega_dot: float = 0.0, lever: float = 0.0
) -> np.ndarray:
    """dh_a/dx, shape (2, 2)."""
    th = float(x[0, 0])
    omega = gyro - float(x[1, 0])
    return np.array([[G * math.cos(th), 2.0 * lever * omega], [-G * math.sin(th), 0.0]])


def mahalanobis2_2d(nu0: float, nu1: float, S: np.ndarray) -> float:
    """``nu' S^-1 nu`` for a 2-vector and a symmetric positive definite 2x2 ``S``.

    The closed form of the 2x2 inverse (``S`` from ``H P H' + R`` is symmetric by
    construction; its mean off-diagonal is used), which spares a LAPACK call per sample.
    """
    a, d = float(S[0, 0]), float(S[1, 1])
    b = 0.5 * (float(S[0, 1]) + float(S[1, 0]))
    return (d * nu0 * nu0 - 2.0 * b * nu0 * nu1 + a * nu1 * nu1) / (a * d - b * b)


def camera_model(x: np.ndarray) -> np.ndarray:
    """h_c(x) = theta, rad, shape (1, 1)."""
    return x[:1, :]


def camera_jacobian(x: np.ndarray) -> np.ndarray:
    """dh_c/dx, shape (1, 2)."""
    return np.array([[1.0, 0.0]])


class Ekf(FilteredEstimate, Block):
    """Extended Kalman filter on x = [theta, b_g] (paper III-C), on filterpy.

    At each sample t_k the prior is corrected with the measurements of t_k, the
    estimate is published, and it is propagated to t_k+1 at ``rate_hz`` with the gyro
    sample as input::

        theta_k+1 = theta_k + (y_g,k - b_g,k) dt + w_theta,   b_g,k+1 = b_g,k + w_b

    i.e. ``F = [[1, -dt], [0, 1]]``, ``B = [dt, 0]^T``, ``Q = diag(sigma_g^2 dt^2,
    sigma_w^2 dt)``. Each sample then updates with the accelerometer through
    :func:`accel_model`, ``h_a = [g sin theta - L omega^2, g cos theta + L omega']``
    with ``omega = y_g - b_g`` and ``L = lever_arm_m`` (``L = 0``: the paper's gravity
    projection ``g [sin theta, cos theta]``; R = sigma_acc^2 I) and, only when ``frame``
    has changed, with the camera ``h_c = theta`` (R = sigma_cam^2).
    The bias estimate is projected onto ``|b_g| <= bias_limit``, the gyro's data-sheet
    offset range (a constrained EKF by estimate projection).
    Outputs: bias_hat, var_theta = P[0, 0] (of the filter's own pitch) and, with
    ``feedback_cutoff_hz > 0`` (1 Hz by default), theta_hat and omega_hat = the output
    of the pre-sampling notch and low-pass (:class:`components.filters.FeedbackFilter`)
    on the filter's pitch and that output's derivative; with ``feedback_cutoff_hz = 0``,
    theta_hat = the filter's pitch and omega_hat = y_g - bias_hat.

    Faults (:class:`components.faults.EkfFaultParams`). ``imu_sample`` says whether the
    IMU sample on the inputs is new. One that is not (lost on the link) is not fused
    again, and the held rate is integrated over the gap. When the counter has not
    advanced for longer than ``imu_timeout_s`` the IMU is stale and the filter
    *coasts*: ``F = I`` (a frozen rate is not integrated, a frozen accelerometer not
    fused), ``P_theta`` grows by ``coast_noise^2 dt`` per sample, the camera alone
    corrects the pitch, and the published rate is 0 (before the feedback low-pass).
    With ``camera_gate > 0`` a camera frame is fused only if its innovation passes the
    chi-square gate ``nu^2 / (P_theta + R) <= camera_gate``: a pitch that truly moved
    while the filter was blind is admitted because ``P_theta`` has grown with it, and a
    gated frame raises the variance R the next frames are fused with (a noise burst).
    The camera is stale when ``frame`` has not advanced for longer than
    ``camera_timeout_s`` (reported; the accelerometer keeps the pitch observable).
    Extra outputs: ``age``, the time since the last fresh IMU sample, and ``stale``
    (:data:`STALE_IMU`, :data:`STALE_CAMERA`).
    """

    SAMPLE_RATE_ATTR = "rate_hz"
    INPUTS = ESTIMATOR_INPUTS
    OUTPUTS = ESTIMATOR_OUTPUTS + EKF_HEALTH_OUTPUTS

    def __init__(self, params: EkfParams | None = None) -> None:
        super().__init__()
        self.params = params or EkfParams()
        self.reset()

    def reset(self) -> None:
        """Initial estimate and covariance from the parameters."""
        p = self.params
        dt = 1.0 / p.rate_hz
        f = ExtendedKalmanFilter(dim_x=2, dim_z=2)
        f.x = np.array([[p.theta0], [0.0]])
        f.P = np.diag([p.var_theta0, p.var_bias0])
        f.F = np.array([[1.0, -dt], [0.0, 1.0]])
        f.B = np.array([[dt], [0.0]])
        f.Q = np.diag([(p.sigma_gyro * dt) ** 2, p.sigma_bias_walk**2 * dt])
        self.q_theta = float(f.Q[0, 0])
        self.Q_coast = np.diag([p.coast_noise**2 * dt, p.sigma_bias_walk**2 * dt])
        self.filter = f
        self.R_acc = np.eye(2) * p.sigma_acc**2
        self.R_cam = np.array([[p.sigma_cam**2]])
        self.clock = SampleClock(p.rate_hz)
        self.last_frame = 0.0
        self.last_gyro: float | None = None
        self.last_gyro_t = 0.0
        self.omega_dot = self.excess = 0.0
        self.gated = 0
        self.last_sample = 0.0
        self.imu_t = 0.0  # instant of the last fresh IMU sample, s
        self.frame_t: float | None = None  # instant of the last new frame, s
        self.coasting = False
        self.camera_stale = False
        self.frames_gated = 0
        self.camera_excess, self.camera_excess_t = 0.0, 0.0
        self.feedback = FeedbackFilter.from_params(p)
        self._publish(0.0, None)

    def _step(self, t: float, h: float) -> None:
        u = self.u
        f = self.filter
        p = self.params
        for instant in self.clock.due(t, h):
            if u["imu_sample"] == 0:
                continue  # nothing delivered over the BLE link yet: keep the initial prior
            fresh = u["imu_sample"] != self.last_sample
            if fresh:
                self.last_sample, self.imu_t = u["imu_sample"], instant
            self.coasting = instant - self.imu_t > p.imu_timeout_s + TIME_EPS
            # x is the prior for this sample instant: correct it with the measurements
            # taken now, publish the estimate at t_k, then propagate to t_k+1 with y_g,k.
            if fresh:
                self._fuse_accelerometer(instant)
            if self.frame_t is None:
                self.frame_t = instant  # a camera that never delivers goes stale from here
            if u["frame"] != self.last_frame:
                self.last_frame, self.frame_t = u["frame"], instant
                z_cam = np.array([[u["theta_cam"]]])
                R_cam = self._camera_consistent(z_cam, instant)
                if R_cam is not None:
                    f.update(z_cam, camera_jacobian, camera_model, R=R_cam)
            # A bias beyond the gyro's data-sheet offset is not a bias: an update that
            # pushes it there (a large innovation taken through the linearisation, as
            # the accelerometer's pull after an outlier frame) is projected back.
            f.x[1, 0] = min(max(f.x[1, 0], -p.bias_limit), p.bias_limit)
            self.camera_stale = instant - self.frame_t > p.camera_timeout_s + TIME_EPS
            if self.coasting:
                self._publish(float(f.x[1, 0]), instant)  # rate unknown: 0
                f.P = f.P + self.Q_coast  # F = I: theta and b_g held, uncertainty grows
                f.x_prior, f.P_prior = f.x.copy(), f.P.copy()
            elif fresh:
                self._publish(u["gyro"], instant)
                f.predict(u=np.array([[u["gyro"]]]))
            else:
                self._bridge(instant)

    def _fuse_accelerometer(self, instant: float) -> None:
        """Update with a fresh accelerometer sample and set the rate-integration noise."""
        u, f, p = self.u, self.filter, self.params
        z_acc = np.array([[u["acc_x"]], [u["acc_z"]]])
        gyro = u["gyro"]
        omega_dot = 0.0
        if self.last_gyro is not None:
            gap = round((instant - self.last_gyro_t) * p.rate_hz)
            if gap / p.rate_hz <= p.imu_timeout_s + TIME_EPS:  # not across a coast
                omega_dot = (gyro - self.last_gyro) * p.rate_hz / gap
        self.last_gyro, self.last_gyro_t = gyro, instant
        args = (gyro, omega_dot, p.lever_arm_m)
        H, hx = accel_jacobian(f.x, *args), accel_model(f.x, *args)
        if self._consistent(z_acc, H, hx):
            # filterpy evaluates both at the same prior f.x: hand it the values just made.
            f.update(z_acc, lambda _x: H, lambda _x: hx, R=self.R_acc)
        # Holding the sampled rate over dt integrates it with an error of about half
        # the rate change per sample: large through an impact, nil at rest. Only the
        # change beyond what the gyro noise explains counts.
        dt = 1.0 / p.rate_hz
        excess = max(abs(omega_dot * dt) - 3.0 * math.sqrt(2.0) * p.sigma_gyro, 0.0)
        f.Q[0, 0] = self.q_theta + (0.5 * excess * dt) ** 2
        self.omega_dot, self.excess = omega_dot, excess

    def _bridge(self, instant: float) -> None:
        """Propagate over the interval of a lost sample with the last fresh rate held.

        Held over ``n`` more intervals, the rate is about ``n + 1/2`` rate changes off
        (half of one for a fresh sample), and the integration noise counts them.
        """
        f, p = self.filter, self.params
        n = round((instant - self.last_gyro_t) * p.rate_hz)
        gyro = self.u["gyro"]  # the last fresh sample, held on the inputs
        self._publish(gyro, instant)
        f.Q[0, 0] = self.q_theta + ((n + 0.5) * self.excess / p.rate_hz) ** 2
        f.predict(u=np.array([[gyro]]))

    def _consistent(self, z: np.ndarray, H: np.ndarray, hx: np.ndarray) -> bool:
        """Chi-square gate on the accelerometer innovation (impacts, unmodelled transients).

        ``nu' S^-1 nu <= accel_gate`` with ``S = H P H' + R``; a gate of 0 accepts all.
        """
        gate = self.params.accel_gate
        if gate <= 0.0:
            return True
        nu = z - hx
        S = H @ self.filter.P @ H.T + self.R_acc
        if mahalanobis2_2d(float(nu[0, 0]), float(nu[1, 0]), S) <= gate:
            self.gated = 0
            return True
        # An outlier is brief; an innovation that persists is the estimate that is wrong
        # (after an impact, say), so after a run of rejections the samples count again.
        self.gated += 1
        return self.gated > self.params.gate_run

    def _camera_consistent(self, z: np.ndarray, instant: float) -> np.ndarray | None:
        """The camera variance to fuse the frame ``z`` with, or None if it is gated out.

        Chi-square gate ``nu^2 / (P_theta + R) <= camera_gate`` (0: every frame, with
        sigma_cam^2). A gated frame also says how noisy the camera is now (a burst):
        ``nu^2 - P_theta``; the frames that pass are fused with that variance, which
        decays back to sigma_cam^2 with the time constant ``camera_trust_s``.
        """
        p = self.params
        if p.camera_gate <= 0.0:
            return self.R_cam
        P = float(self.filter.P[0, 0])
        base = float(self.R_cam[0, 0])
        age = instant - self.camera_excess_t
        excess = self.camera_excess * math.exp(-age / p.camera_trust_s)
        nu = float(z[0, 0] - self.filter.x[0, 0])
        if nu * nu <= p.camera_gate * (P + base + excess):
            return np.array([[base + excess]])
        self.frames_gated += 1
        self.camera_excess = max(excess, nu * nu - P - base)
        self.camera_excess_t = instant
        return None

    def _publish(self, gyro: float, instant: float | None) -> None:
        x, P = self.filter.x, self.filter.P
        self.posterior = (x.copy(), P.copy())
        theta, omega = float(x[0, 0]), gyro - float(x[1, 0])
        if self.feedback.w > 0.0:
            if instant is None:
                self.feedback.state = None
            else:
                theta, omega = self.feedback.update(theta, instant)
        self.y["theta_hat"] = theta
        self.y["bias_hat"] = float(x[1, 0])
        self.y["omega_hat"] = omega
        self.y["var_theta"] = float(P[0, 0])
        self.y["age"] = 0.0 if instant is None else instant - self.imu_t
        stale = (STALE_IMU if self.coasting else 0) | (STALE_CAMERA if self.camera_stale else 0)
        self.y["stale"] = float(stale)


class CameraOnlyEstimator(FilteredEstimate, Block):
    """Camera-only feedback (paper IV-B, cases B and C).

    With the feedback filter (``feedback_cutoff_hz > 0``, the default), theta_hat and
    omega_hat are the output of :class:`components.filters.FeedbackFilter` on the held
    camera sample and its derivative; ``velocity_window_s`` and ``window`` then do not
    enter. With ``feedback_cutoff_hz = 0``, theta_hat is the latest held camera sample
    and omega_hat differences the held camera value over ``velocity_window_s`` (what a
    controller that only receives the latest measurement can do: with a 10 Hz MPC and a
    5 Hz camera it alternates between 0 and twice the mean rate, the paper's "acting on
    stale state information"); with ``velocity_window_s = 0`` it is the least-squares
    slope of the last ``window`` held samples against their arrival times. The inputs
    are polled at ``rate_hz``.
    bias_hat = 0 and var_theta = sigma_cam^2 while frames arrive; when ``frame`` has not
    advanced for longer than ``stale_timeout_s`` the camera is stale and
    ``var_theta = sigma_cam^2 + coast_noise^2 age`` grows with the age of the last frame
    (:class:`components.faults.CameraOnlyFaultParams`).
    """

    SAMPLE_RATE_ATTR = "rate_hz"
    INPUTS = ESTIMATOR_INPUTS
    OUTPUTS = ESTIMATOR_OUTPUTS

    def __init__(self, params: CameraOnlyParams | None = None) -> None:
        super().__init__()
        self.params = params or CameraOnlyParams()
        self.reset()

    def reset(self) -> None:
        """No samples yet: theta_hat = theta0, omega_hat = 0."""
        p = self.params
        self.clock = SampleClock(p.rate_hz)
        self.samples: deque[tuple[float, float]] = deque(maxlen=p.window)
        self.last_frame = 0.0
        self.held: deque[tuple[float, float]] = deque()
        self.seen_frame = 0.0
        self.frame_t: float | None = None  # instant of the last new frame, s
        self.stale = False
        self.feedback = FeedbackFilter.from_params(p)
        self.y.update(theta_hat=p.theta0, omega_hat=0.0, bias_hat=0.0, var_theta=p.sigma_cam**2)

    def _track_frames(self, instant: float) -> None:
        """Age of the last frame at ``instant`` (s); a stale camera's variance grows with it."""
        p = self.params
        if self.frame_t is None or self.u["frame"] != self.seen_frame:
            self.seen_frame, self.frame_t = self.u["frame"], instant
        age = instant - self.frame_t
        self.stale = age > p.stale_timeout_s + TIME_EPS
        var = p.sigma_cam**2
        self.y["var_theta"] = var + p.coast_noise**2 * age if self.stale else var

    def _difference(self, instant: float, window: float) -> None:
        """omega_hat from the held camera value now and one window ago (once frames exist)."""
        u = self.u
        value = u["theta_cam"] if u["frame"] > 0 else math.nan
        self.held.append((instant, value))
        while len(self.held) > 1 and self.held[1][0] <= instant - window + 1e-9:
            self.held.popleft()
        t0, v0 = self.held[0]
        if instant - t0 >= window - 1e-9 and not (math.isnan(v0) or math.isnan(value)):
            self.y["omega_hat"] = (value - v0) / (instant - t0)

    def _step(self, t: float, h: float) -> None:
        u = self.u
        window = self.params.velocity_window_s
        for instant in self.clock.due(t, h):
            self._track_frames(instant)
            if self.feedback.w > 0.0:
                if u["frame"] > 0:
                    theta, omega = self.feedback.update(u["theta_cam"], instant)
                    self.y["theta_hat"], self.y["omega_hat"] = theta, omega
                continue
            if window > 0.0:
                self._difference(instant, window)
            if u["frame"] == self.last_frame:
                continue
            self.last_frame = u["frame"]
            self.samples.append((instant, u["theta_cam"]))
            self.y["theta_hat"] = u["theta_cam"]
            if window == 0.0 and len(self.samples) >= 2:
                ts = np.array([s[0] for s in self.samples])
                th = np.array([s[1] for s in self.samples])
                ts = ts - ts.mean()
                self.y["omega_hat"] = float(ts @ (th - th.mean()) / (ts @ ts))
