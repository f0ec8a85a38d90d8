"""Parameters of the sensors and the estimators: the IMU, the camera, the EKF and the
camera-only estimator (units and sources: :mod:`components.parameters`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..base import parameter
from ..faults import (
    CameraOnlyFaultParams,
    EkfFaultParams,
    SensorFaultParams,
    fault_seed_parameter,
)
from ..filters import FeedbackFilterParams
from .plant import PlantParams


@dataclass(frozen=True)
class ImuParams(SensorFaultParams):
    """ICM-20948 IMU at the capsule centre (paper II-C and III-C), with its faults."""

    rate_hz: float = parameter(50.0, "Hz", "IMU sample rate", "paper III-C", low=0.0, low_open=True)
    gyro_noise: float = parameter(
        1.3e-3,
        "rad/s",
        "gyro white noise n_g, standard deviation per sample",
        "datasheet: 0.015 dps/sqrt(Hz) over a 25 Hz bandwidth",
        low=0.0,
    )
    gyro_bias0: float = parameter(
        0.087,
        "rad/s",
        "initial gyro bias b_g",
        "datasheet: the ICM-20948 zero-rate offset limit, +-5 dps = 0.087 rad/s "
        "(an uncalibrated part; docs/calibration.md)",
    )
    gyro_bias_walk: float = parameter(
        2.0e-4,
        "rad/s/sqrt(s)",
        "gyro bias random-walk density (b_g slowly varying, paper III-C)",
        "assumed: ICM-20948 class MEMS gyro",
        low=0.0,
    )
    acc_noise: float = parameter(
        0.011,
        "m/s2",
        "accelerometer white noise n_a, standard deviation per sample",
        "datasheet: 230 ug/sqrt(Hz) over a 25 Hz bandwidth",
        low=0.0,
    )
    acc_offset_x: float = parameter(
        0.0,
        "m/s2",
        "accelerometer zero-g offset along the body axis",
        "datasheet: ICM-20948 initial tolerance +-25 mg component-level, +-50 mg "
        "board-level (DS-000189 Table 2); 0: a part calibrated at rest",
    )
    acc_offset_z: float = parameter(
        0.0, "m/s2", "accelerometer zero-g offset normal to the body axis", "= acc_offset_x"
    )
    latency_s: float = parameter(
        0.02,
        "s",
        "delay from a sample to the IMU output (BLE notification, Bleak decoding)",
        "assumed: one 20 ms BLE connection interval, one sample per interval at 50 Hz "
        "(paper II-C streams the IMU over BLE; docs/calibration.md)",
        low=0.0,
    )
    seed: int = parameter(1, "1", "random seed", "scenario", low=0)


@dataclass(frozen=True)
class CameraParams(SensorFaultParams):
    """The front camera tracking the fiducial bands (paper II-A, III-C, IV-B), with its faults."""

    frame_rate_hz: float = parameter(
        30.0, "Hz", "acquisition rate", "paper III-C: 30 fps", low=0.0, low_open=True
    )
    hold_rate_hz: float = parameter(
        30.0,
        "Hz",
        "rate of the sample-and-hold downsampling (30, 5 or 1 Hz in the paper)",
        "paper IV-B",
        low=0.0,
        low_open=True,
    )
    latency_s: float = parameter(
        0.0,
        "s",
        "delay from capture to the held output (image processing, TCP/IP)",
        "assumed: 0, a frame processed within its capture period; 33-100 ms by the latency sweep",
        low=0.0,
    )
    noise: float = parameter(
        math.radians(0.3),
        "rad",
        "camera pitch noise v_cam, standard deviation",
        "assumed: sub-degree fiducial tracking",
        low=0.0,
    )
    seed: int = parameter(2, "1", "random seed", "scenario", low=0)
    fault_seed: int = fault_seed_parameter(12)


@dataclass(frozen=True)
class EkfParams(EkfFaultParams, FeedbackFilterParams):
    """EKF on [theta, b_g] (paper III-C), tolerant of stale sensors and camera outliers."""

    rate_hz: float = parameter(
        ImuParams.rate_hz,
        "Hz",
        "propagation rate (IMU rate)",
        "= ImuParams.rate_hz",
        low=0.0,
        low_open=True,
    )
    sigma_gyro: float = parameter(
        ImuParams.gyro_noise,
        "rad/s",
        "gyro noise assumed by the filter",
        "= ImuParams.gyro_noise",
        low=0.0,
        low_open=True,
    )
    sigma_bias_walk: float = parameter(
        ImuParams.gyro_bias_walk,
        "rad/s/sqrt(s)",
        "bias random walk assumed by the filter",
        "= ImuParams.gyro_bias_walk",
        low=0.0,
        low_open=True,
    )
    sigma_acc: float = parameter(
        0.5,
        "m/s2",
        "accelerometer error assumed by the filter after the rigid-body compensation of a_lin",
        "design: the differenced omega' lags half a sample (a third of L theta'' at 5 Hz, "
        "0.07 m/s2 per degree of residual oscillation) plus the lever arm's model error; "
        "noise 0.011 m/s2 (ImuParams)",
        low=0.0,
        low_open=True,
    )
    sigma_cam: float = parameter(
        CameraParams.noise,
        "rad",
        "camera noise assumed by the filter",
        "= CameraParams.noise",
        low=0.0,
        low_open=True,
    )
    lever_arm_m: float = parameter(
        PlantParams().L,
        "m",
        "contact to IMU distance L of the rigid-body acceleration in h_a (0: gravity only)",
        "= PlantParams.L, derived from the geometry (components/geometry.py)",
        low=0.0,
    )
    accel_gate: float = parameter(
        13.8,
        "1",
        "chi-square gate on the accelerometer innovation (0: accept every sample)",
        "chi-square, 2 degrees of freedom, 99.9 %",
        low=0.0,
    )
    gate_run: int = parameter(
        5,
        "1",
        "consecutive gated accelerometer samples after which they are accepted again",
        "design: 0.1 s at 50 Hz, shorter than any rest after an impact",
        low=0,
    )
    theta0: float = parameter(0.0, "rad", "initial estimate", "scenario")
    var_theta0: float = parameter(
        math.radians(5.0) ** 2, "rad2", "initial pitch variance", "assumed", low=0.0, low_open=True
    )
    var_bias0: float = parameter(
        0.03**2,
        "rad2/s2",
        "initial bias variance",
        "assumed: ICM-20948 offset spread",
        low=0.0,
        low_open=True,
    )


@dataclass(frozen=True)
class CameraOnlyParams(CameraOnlyFaultParams, FeedbackFilterParams):
    """Camera-only estimator, the paper's cases B and C, detecting a stale camera."""

    rate_hz: float = parameter(
        50.0, "Hz", "polling rate of the frame counter", "assumed", low=0.0, low_open=True
    )
    window: int = parameter(
        2,
        "1",
        "number of held camera samples in the least-squares velocity fit (used with "
        "feedback_cutoff_hz = 0 and velocity_window_s = 0)",
        "assumed: finite difference of the last two samples",
        low=2,
        high=50,
    )
    sigma_cam: float = parameter(
        CameraParams.noise,
        "rad",
        "camera noise, reported as var_theta",
        "= CameraParams.noise",
        low=0.0,
    )
    theta0: float = parameter(0.0, "rad", "estimate before the first frame", "scenario")
    velocity_window_s: float = parameter(
        0.1,
        "s",
        "with feedback_cutoff_hz = 0, omega_hat = (held theta now - held theta one window "
        "ago) / window; 0: fit over frames (with the low-pass, omega_hat is its derivative)",
        "paper IV-B: the MPC differences the latest measurement at its own update (10 Hz)",
        low=0.0,
    )
