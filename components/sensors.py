"""Sensor models: the IMU at the capsule centre and the front-facing camera (paper II-C, III-C)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .base import Block, Port, SampleClock, deliver, delivery_due
from .faults import FaultInjector
from .parameters import CameraParams, G, ImuParams


class Imu(Block):
    """ICM-20948 gyro and accelerometer, sampled at ``rate_hz``.

    At each sample instant ``t_k = k / rate_hz`` (paper III-C)::

        y_g = omega + b_g + n_g,          b_g(t_k+1) = b_g(t_k) + sigma_w sqrt(dt) w_k
        [a_x, a_z] = [f_x, f_z] + [o_x, o_z] + n_a   (gravity projection + a_lin, offsets)

    o_x, o_z are the accelerometer's zero-g offsets (``acc_offset_x``, ``acc_offset_z``),
    which the paper's EKF on [theta, b_g] does not estimate. n_g, n_a and w_k are
    independent standard normals scaled by their standard
    deviations, drawn from a PCG64 generator seeded by ``seed``. Sample ``k`` appears
    on the outputs at ``t_k + latency_s`` (the BLE link of paper II-C), at the first
    communication point at or after that instant, and holds until the next; ``sample``
    counts the samples delivered (0 before the first, whose outputs are placeholders).

    Faults (:class:`components.faults.SensorFaultParams`, off by default): in the fault
    window a sample is lost with probability ``dropout_prob`` (``sample`` does not
    advance), is delayed by up to ``latency_jitter_s`` more, and carries extra noise of
    ``burst_scale`` times the gyro and accelerometer standard deviations.
    """

    SAMPLE_RATE_ATTR = "rate_hz"
    INPUTS = (
        Port("omega", "rad/s", "true pitch rate"),
        Port("f_x", "m/s2", "true specific force along the body axis"),
        Port("f_z", "m/s2", "true specific force normal to the body axis", G),
    )
    OUTPUTS = (
        Port("gyro", "rad/s", "gyro pitch-rate measurement y_g"),
        Port("acc_x", "m/s2", "accelerometer, body axis"),
        Port("acc_z", "m/s2", "accelerometer, normal to the body axis", G),
        Port("sample", "1", "count of IMU samples delivered", kind="Integer"),
    )

    def __init__(self, params: ImuParams | None = None) -> None:
        super().__init__()
        self.params = params or ImuParams()
        self.reset()

    def reset(self) -> None:
        """Seeded generator, initial bias, first sample at t = 0."""
        p = self.params
        self.rng = np.random.Generator(np.random.PCG64(p.seed))
        self.clock = SampleClock(p.rate_hz)
        self.bias = p.gyro_bias0
        self.pipeline: deque[tuple[float, tuple[float, float, float]]] = deque()
        self.delivered = 0
        self.faults = FaultInjector(p)
        self.y.update(gyro=0.0, acc_x=0.0, acc_z=G, sample=0.0)

    def _step(self, t: float, h: float) -> None:
        p = self.params
        dt = 1.0 / p.rate_hz
        for instant in self.clock.due(t, h):
            n = self.rng.standard_normal(4)
            sample = (
                self.u["omega"] + self.bias + p.gyro_noise * float(n[0]),
                self.u["f_x"] + p.acc_offset_x + p.acc_noise * float(n[1]),
                self.u["f_z"] + p.acc_offset_z + p.acc_noise * float(n[2]),
            )
            self.bias += p.gyro_bias_walk * math.sqrt(dt) * float(n[3])
            if self.faults.lost(instant):
                continue
            if self.faults.active(instant) and p.burst_scale > 0.0:
                extra = self.faults.burst(instant, (p.gyro_noise, p.acc_noise, p.acc_noise))
                sample = (sample[0] + extra[0], sample[1] + extra[1], sample[2] + extra[2])
            due = self.faults.delivery(instant, instant + p.latency_s)
            self.pipeline.append((due, sample))
        for gyro, acc_x, acc_z in deliver(self.pipeline, t):
            self.delivered += 1
            self.y.update(gyro=gyro, acc_x=acc_x, acc_z=acc_z, sample=float(self.delivered))


class Camera(Block):
    """Pitch observation ``y_cam = theta + v_cam`` with sample-and-hold and latency.

    The camera acquires at ``frame_rate_hz``; the sample-and-hold keeps the latest
    frame acquired at or before each hold instant ``m / hold_rate_hz`` (paper III-C,
    "downsampled and held"). That frame's value appears on ``theta_cam`` at
    ``m / hold_rate_hz + latency_s`` and ``frame`` then counts ``m + 1``, so ``frame``
    changes only when a new held sample appears. Before the first, ``frame = 0``.

    Faults (:class:`components.faults.SensorFaultParams`, off by default): in the fault
    window a held sample is lost with probability ``dropout_prob`` (``frame`` does not
    advance), is delayed by up to ``latency_jitter_s`` more, and a frame acquired there
    carries extra noise of ``burst_scale`` times ``noise``.
    """

    SAMPLE_RATE_ATTR = "hold_rate_hz"
    INPUTS = (Port("theta", "rad", "true pitch angle", display_unit="deg"),)
    OUTPUTS = (
        Port("theta_cam", "rad", "held camera pitch measurement", display_unit="deg"),
        Port("frame", "1", "count of held samples published", kind="Integer"),
    )

    def __init__(self, params: CameraParams | None = None) -> None:
        super().__init__()
        self.params = params or CameraParams()
        self.reset()

    def reset(self) -> None:
        """Seeded generator, empty pipeline, frame 0."""
        p = self.params
        self.rng = np.random.Generator(np.random.PCG64(p.seed))
        self.hold_clock = SampleClock(p.hold_rate_hz)
        self.frame_clock = SampleClock(p.frame_rate_hz)
        self.last_frame_value = math.nan
        self.pipeline: deque[tuple[float, float]] = deque()
        self.published = 0
        self.faults = FaultInjector(p)
        self.y.update(theta_cam=0.0, frame=0.0)

    def _step(self, t: float, h: float) -> None:
        # Stepped every millisecond, the camera mostly has nothing to acquire, hold or
        # publish: each is looked at only when due.
        if self.frame_clock.pending(t, h) or self.hold_clock.pending(t, h):
            self._sample(t, h)
        if delivery_due(self.pipeline, t):
            for value in deliver(self.pipeline, t):
                self.published += 1
                self.y["theta_cam"] = value
                self.y["frame"] = float(self.published)

    def _sample(self, t: float, h: float) -> None:
        """Acquire and hold at the instants due in ``[t, t + h)``, in time order."""
        p = self.params
        # Merge acquisition and hold instants in time order within [t, t + h).
        frames = list(self.frame_clock.due(t, h))
        holds = list(self.hold_clock.due(t, h))
        fi = 0
        for th in holds:
            while fi < len(frames) and frames[fi] <= th + 1e-9:
                self._acquire(frames[fi])
                fi += 1
            if math.isnan(self.last_frame_value):
                self._acquire(th)  # hold instant before any acquisition: grab one now
            if not self.faults.lost(th):
                due = self.faults.delivery(th, th + p.latency_s)
                self.pipeline.append((due, self.last_frame_value))
        while fi < len(frames):
            self._acquire(frames[fi])
            fi += 1

    def _acquire(self, instant: float) -> None:
        """Take a frame at ``instant`` (s): the pitch plus its noise (and a burst's)."""
        p = self.params
        self.last_frame_value = self.u["theta"] + p.noise * float(self.rng.standard_normal())
        if p.burst_scale > 0.0 and self.faults.active(instant):
            self.last_frame_value += self.faults.burst(instant, (p.noise,))[0]
