"""Faults: the sensor faults a scenario injects, and how the loop rides through them.

**Injection.** A fault scenario carries its faults as data: freezes are the master's override and
release events (``docs/scenarios.md``); what events cannot express, a random loss of
samples, a varying delay, a burst of noise, is a sensor parameter of
:class:`SensorFaultParams`, acting on the samples taken in the fault window
``[fault_start_s, fault_start_s + fault_duration_s)``. The draws come from a
generator of their own (``fault_seed``), so the measurement noise is the same with
and without faults, and with every fault parameter at 0 (the default) no draw is
made and the sensor is exactly the fault-free one.

**Tolerance.** The estimators tell a stale sensor from its sample counter
(:class:`EkfFaultParams`, :class:`CameraOnlyFaultParams`) and report it through their
variance (and, for the EKF, the age of its IMU data); the MPC holds the current of
its last reference while either exceeds a limit (:class:`FallbackParams`). These
are mixins of the components' parameter classes in :mod:`.parameters`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import Parameters, parameter


def fault_seed_parameter(default: int) -> int:
    """The ``fault_seed`` field of a sensor, with the sensor's own default.

    Each sensor has its own default (the IMU 11, the camera 12), so that faults on both
    at once draw from independent streams, as their measurement noise does (seeds 1, 2).
    """
    return parameter(
        default,
        "1",
        "seed of the fault draws (apart from the measurement noise)",
        "scenario: one per sensor, so faults on two sensors draw independently",
        low=0,
    )


@dataclass(frozen=True)
class SensorFaultParams(Parameters):
    """Faults of a sampled sensor over its fault window (all off by default)."""

    dropout_prob: float = parameter(
        0.0,
        "1",
        "probability that a sample of the fault window is lost (its counter does not advance)",
        "fault scenario (0: none)",
        low=0.0,
        high=1.0,
    )
    latency_jitter_s: float = parameter(
        0.0,
        "s",
        "extra delay of a sample of the fault window, uniform in [0, latency_jitter_s]; "
        "samples stay in order",
        "fault scenario (0: none)",
        low=0.0,
    )
    burst_scale: float = parameter(
        0.0,
        "1",
        "extra white noise in the fault window, as a multiple of the sensor's noise "
        "standard deviations",
        "fault scenario (0: none)",
        low=0.0,
    )
    fault_start_s: float = parameter(0.0, "s", "start of the fault window", "scenario", low=0.0)
    fault_duration_s: float = parameter(
        0.0, "s", "length of the fault window (0: to the end of the run)", "scenario", low=0.0
    )
    fault_seed: int = fault_seed_parameter(11)


@dataclass(frozen=True)
class EkfFaultParams(Parameters):
    """Stale sensors and outliers in the EKF (paper III-C's filter made fault tolerant)."""

    imu_timeout_s: float = parameter(
        0.1,
        "s",
        "IMU counter unchanged for longer: the IMU is stale and the filter coasts",
        "design: five periods at 50 Hz; coasting needs six samples lost in a row, "
        "p = 6e-5 at 20 % loss",
        low=0.0,
        low_open=True,
    )
    camera_timeout_s: float = parameter(
        3.0,
        "s",
        "frame counter unchanged for longer: the camera is stale",
        "design: three hold periods of the 1 Hz camera",
        low=0.0,
        low_open=True,
    )
    bias_limit: float = parameter(
        math.radians(5.6),
        "rad/s",
        "largest gyro bias magnitude the estimate may take (projected onto +-bias_limit)",
        "datasheet: the ICM-20948 zero-rate offset limit +-5 dps, plus its variation "
        "+-0.05 dps/degC over the 12 degC from 25 degC to body temperature",
        low=0.0,
        low_open=True,
    )
    camera_gate: float = parameter(
        0.0,
        "1",
        "chi-square gate on the camera innovation (0: accept every frame)",
        "design: off by default, because right after the 90 -> 30 deg fall the filter is "
        "27 deg off with sigma 3.8 deg and a gate would refuse the frame that corrects it; "
        "10.83 (1 degree of freedom, 99.9 %) in the fault scenarios",
        low=0.0,
    )
    camera_trust_s: float = parameter(
        2.0,
        "s",
        "time constant over which the camera variance raised by a gated frame returns to "
        "sigma_cam^2",
        "design: two frames of the 1 Hz camera, 60 at 30 Hz",
        low=0.0,
        low_open=True,
    )
    coast_noise: float = parameter(
        0.01,
        "rad/sqrt(s)",
        "pitch random walk while coasting without IMU: P_theta grows by coast_noise^2 dt "
        "per sample",
        "calibrated: a pitch held by the MPC's safe hold wanders little; coasting through "
        "fault_imu_freeze_ekf the estimate errs by 0.5 deg rms, NEES 0.8",
        low=0.0,
        low_open=True,
    )


@dataclass(frozen=True)
class CameraOnlyFaultParams(Parameters):
    """A stale camera in the camera-only estimator."""

    stale_timeout_s: float = parameter(
        0.5,
        "s",
        "frame counter unchanged for longer: the camera is stale",
        "design: 2.5 hold periods at 5 Hz, 15 at 30 Hz",
        low=0.0,
        low_open=True,
    )
    coast_noise: float = parameter(
        0.05,
        "rad/sqrt(s)",
        "pitch random walk of a stale camera: var_theta = sigma_cam^2 + coast_noise^2 age",
        "design: var_theta passes FallbackParams.fallback_var as the camera goes stale, so "
        "the MPC stops acting on a held frame at once",
        low=0.0,
        low_open=True,
    )


@dataclass(frozen=True)
class FallbackParams(Parameters):
    """When the MPC stops trusting the estimate and holds the current of its last reference."""

    fallback_var: float = parameter(
        math.radians(1.5) ** 2,
        "rad2",
        "var_theta above which the MPC holds (0: never)",
        "design: 5x the largest EKF variance after control start of a nominal 0 -> 30 deg run",
        low=0.0,
    )
    fallback_age_s: float = parameter(
        0.25,
        "s",
        "age of the estimate's data above which the MPC holds (0: never)",
        "design: beyond EkfFaultParams.imu_timeout_s, so a lost sample or two is ridden through",
        low=0.0,
    )
    recover_s: float = parameter(
        0.5,
        "s",
        "time within both limits before the MPC resumes",
        "design: five control periods of healthy data",
        low=0.0,
    )


class FaultInjector:
    """The seeded fault draws of one sensor.

    Parameters
    ----------
    params : SensorFaultParams
        The sensor's parameters.
    """

    def __init__(self, params: SensorFaultParams) -> None:
        self.params = params
        self.rng = np.random.Generator(np.random.PCG64(params.fault_seed))
        end = params.fault_start_s + params.fault_duration_s
        self.end = end if params.fault_duration_s > 0.0 else math.inf
        self.last_delivery = -math.inf

    def active(self, instant: float) -> bool:
        """Is the sample instant ``instant`` (s) in the fault window?"""
        return self.params.fault_start_s <= instant < self.end

    def lost(self, instant: float) -> bool:
        """Is the sample taken at ``instant`` lost (probability ``dropout_prob``)?"""
        p = self.params.dropout_prob
        return p > 0.0 and self.active(instant) and float(self.rng.random()) < p

    def burst(self, instant: float, sigmas: tuple[float, ...]) -> tuple[float, ...]:
        """Extra noise on a sample's channels of standard deviations ``sigmas`` (zeros outside)."""
        scale = self.params.burst_scale
        if scale <= 0.0 or not self.active(instant):
            return (0.0,) * len(sigmas)
        n = self.rng.standard_normal(len(sigmas))
        return tuple(scale * s * float(x) for s, x in zip(sigmas, n, strict=True))

    def delivery(self, instant: float, due: float) -> float:
        """Delivery time (s) of the sample of ``instant`` nominally due at ``due``, in order.

        In the fault window the delay grows by a uniform draw in ``[0, latency_jitter_s]``;
        a sample never overtakes the one before it (an ordered link), so it waits for it.
        """
        jitter = self.params.latency_jitter_s
        if jitter <= 0.0:
            return due
        if self.active(instant):
            due += jitter * float(self.rng.random())
        due = max(due, self.last_delivery)
        self.last_delivery = due
        return due
