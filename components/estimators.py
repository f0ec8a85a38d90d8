"""Pitch estimators for the estimator slot: the EKF (paper III-C) and camera-only (cases B, C).

Both have the same interface: inputs ``gyro, acc_x, acc_z, theta_cam, frame``;
outputs ``theta_hat, omega_hat, bias_hat, var_theta``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .base import Block, Port, SampleClock
from .filters import CriticalLowPass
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


def camera_model(x: np.ndarray) -> np.ndarray:
    """h_c(x) = theta, rad, shape (1, 1)."""
    return x[:1, :]


def camera_jacobian(x: np.ndarray) -> np.ndarray:
    """dh_c/dx, shape (1, 2)."""
    return np.array([[1.0, 0.0]])


class Ekf(Block):
    """Extended Kalman filter on x = [theta, b_g] (paper III-C), on filterpy.

    At each sample t_k the prior is corrected with the measurements of t_k, the
    estimate is published, and it is propagated to t_k+1 at ``rate_hz`` with the gyro
    sample as input::

        theta_k+1 = theta_k + (y_g,k - b_g,k) dt + w_theta,   b_g,k+1 = b_g,k + w_b

    i.e. ``F = [[1, -dt], [0, 1]]``, ``B = [dt, 0]^T``, ``Q = diag(sigma_g^2 dt^2,
    sigma_w^2 dt)``. Each sample then updates with the accelerometer through
    ``h_a = g [sin theta, cos theta]`` (R = sigma_acc^2 I) and, only when ``frame``
    has changed, with the camera ``h_c = theta`` (R = sigma_cam^2).
    Outputs: theta_hat, bias_hat, omega_hat = y_g - bias_hat, var_theta = P[0, 0].
    """

    SAMPLE_RATE_ATTR = "rate_hz"
    INPUTS = ESTIMATOR_INPUTS
    OUTPUTS = ESTIMATOR_OUTPUTS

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
        self.filter = f
        self.R_acc = np.eye(2) * p.sigma_acc**2
        self.R_cam = np.array([[p.sigma_cam**2]])
        self.clock = SampleClock(p.rate_hz)
        self.last_frame = 0.0
        self.last_gyro: float | None = None
        self.gated = 0
        self.feedback = CriticalLowPass(p.feedback_cutoff_hz)
        self._publish(0.0, None)

    def _step(self, t: float, h: float) -> None:
        u = self.u
        f = self.filter
        p = self.params
        for instant in self.clock.due(t, h):
            if u["imu_sample"] == 0:
                continue  # nothing delivered over the BLE link yet: keep the initial prior
            # x is the prior for this sample instant: correct it with the measurements
            # taken now, publish the estimate at t_k, then propagate to t_k+1 with y_g,k.
            z_acc = np.array([[u["acc_x"]], [u["acc_z"]]])
            gyro = u["gyro"]
            omega_dot = 0.0 if self.last_gyro is None else (gyro - self.last_gyro) * p.rate_hz
            self.last_gyro = gyro
            args = (gyro, omega_dot, p.lever_arm_m)
            if self._consistent(z_acc, accel_jacobian(f.x, *args), accel_model(f.x, *args)):
                f.update(z_acc, accel_jacobian, accel_model, R=self.R_acc, args=args, hx_args=args)
            if u["frame"] != self.last_frame:
                self.last_frame = u["frame"]
                f.update(np.array([[u["theta_cam"]]]), camera_jacobian, camera_model, R=self.R_cam)
            self._publish(u["gyro"], instant)
            # Holding the sampled rate over dt integrates it with an error of about half
            # the rate change per sample: large through an impact, nil at rest. Only the
            # change beyond what the gyro noise explains counts.
            dt = 1.0 / p.rate_hz
            excess = max(abs(omega_dot * dt) - 3.0 * math.sqrt(2.0) * p.sigma_gyro, 0.0)
            f.Q[0, 0] = self.q_theta + (0.5 * excess * dt) ** 2
            f.predict(u=np.array([[u["gyro"]]]))

    def _consistent(self, z: np.ndarray, H: np.ndarray, hx: np.ndarray) -> bool:
        """Chi-square gate on the accelerometer innovation (impacts, unmodelled transients).

        ``nu' S^-1 nu <= accel_gate`` with ``S = H P H' + R``; a gate of 0 accepts all.
        """
        gate = self.params.accel_gate
        if gate <= 0.0:
            return True
        nu = z - hx
        S = H @ self.filter.P @ H.T + self.R_acc
        if float((nu.T @ np.linalg.solve(S, nu)).item()) <= gate:
            self.gated = 0
            return True
        # An outlier is brief; an innovation that persists is the estimate that is wrong
        # (after an impact, say), so after a run of rejections the samples count again.
        self.gated += 1
        return self.gated > self.params.gate_run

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


class CameraOnlyEstimator(Block):
    """Camera-only feedback (paper IV-B, cases B and C).

    theta_hat is the latest held camera sample. omega_hat differences the held camera
    value over ``velocity_window_s`` (what a controller that only receives the latest
    measurement can do: with a 10 Hz MPC and a 5 Hz camera it alternates between 0 and
    twice the mean rate, the paper's "acting on stale state information"); with
    ``velocity_window_s = 0`` it is the least-squares slope of the last ``window`` held
    samples against their arrival times. The inputs are polled at ``rate_hz``.
    bias_hat = 0 and var_theta = sigma_cam^2.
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
        self.feedback = CriticalLowPass(p.feedback_cutoff_hz)
        self.y.update(theta_hat=p.theta0, omega_hat=0.0, bias_hat=0.0, var_theta=p.sigma_cam**2)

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
