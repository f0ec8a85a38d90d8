"""In-process closed loop of the plain components, without FMI (paper IV-B).

Assembles plant, drivers, IMU, camera, an estimator and a controller at the paper's
rates on a 1 ms communication grid, in Gauss-Seidel order along the signal chain
(sensors -> estimator -> controller -> drivers -> plant) so that each block sees its
upstream blocks' outputs of the same communication point. Sampled blocks act on
their own exact clocks (``k / rate``). This is the reference the multi-rate master
(``harness``) is checked against.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .base import Block
from .controllers import PATTERN_CHOICES, MpcController, OnOffController
from .driver import CurrentDriver
from .dynamics import holding_pattern, pitch_mode_hz
from .estimators import CameraOnlyEstimator, Ekf
from .parameters import (
    DIAGONAL,
    THETA_REF,
    CameraOnlyParams,
    CameraParams,
    DriverParams,
    EkfParams,
    ImuParams,
    MpcParams,
    OnOffParams,
    PlantParams,
)
from .plant import Plant
from .schedule import controller_model
from .sensors import Camera, Imu

STRATEGIES = ("onoff", "mpc_cam30", "mpc_cam5", "mpc_ekf_cam1")
MANEUVERS = {"0to30": (0.0, 0.0), "90to30": (90.0, 0.3)}
"""maneuver -> (initial pitch deg, pre-actuation current A); paper IV-B."""
PREACT_DURATION_S = 0.15
"""Pre-actuation duration for 90 -> 30, s (paper IV-B)."""


@dataclass(frozen=True)
class LoopConfig:
    """Parameters of every block of one closed loop."""

    plant: PlantParams = field(default_factory=PlantParams)
    driver: DriverParams = field(default_factory=DriverParams)
    imu: ImuParams = field(default_factory=ImuParams)
    camera: CameraParams = field(default_factory=CameraParams)
    estimator: EkfParams | CameraOnlyParams = field(default_factory=CameraOnlyParams)
    controller: MpcParams | OnOffParams = field(default_factory=MpcParams)
    theta_ref: float = THETA_REF


def operating_pattern(
    controller: MpcParams | OnOffParams, theta_ref: float
) -> tuple[float, float, float, float]:
    """The excitation pattern the controller holds the target ``theta_ref`` (rad) with."""
    if not isinstance(controller, MpcParams):
        return DIAGONAL  # the on-off controller's pair
    choices = PATTERN_CHOICES[controller.pattern]
    if len(choices) == 1:
        first = choices[0]
        return (first[0], first[1], first[2], first[3])
    limit = controller.reach_fraction * controller.u_max
    return holding_pattern(controller_model(controller, DIAGONAL, 0.0), theta_ref, limit)


def operating_mode_hz(controller: MpcParams | OnOffParams, theta_ref: float) -> float:
    """The pitch mode (Hz) at the target ``theta_ref`` (rad), held by the pattern the
    controller chooses there, from the controller's copy of the model."""
    pattern = operating_pattern(controller, theta_ref)
    return pitch_mode_hz(controller_model(controller, pattern, 0.0), theta_ref)


def retarget(cfg: LoopConfig, theta_ref: float) -> LoopConfig:
    """``cfg`` with the target ``theta_ref`` (rad) and the estimator's notch at the pitch
    mode there (:func:`operating_mode_hz`); a notch switched off (0) stays off."""
    est = cfg.estimator
    if est.notch_hz > 0.0:
        est = dataclasses.replace(est, notch_hz=operating_mode_hz(cfg.controller, theta_ref))
    return dataclasses.replace(cfg, theta_ref=theta_ref, estimator=est)


def paper_config(
    strategy: str, maneuver: str, theta_ref: float | None = None, **overrides: object
) -> LoopConfig:
    """The paper's case ``strategy`` x ``maneuver`` (IV-B) with default parameters.

    ``theta_ref`` (rad) replaces the paper's 30 deg target through :func:`retarget`.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; expected one of {STRATEGIES}")
    if maneuver not in MANEUVERS:
        raise ValueError(f"unknown maneuver {maneuver!r}; expected one of {tuple(MANEUVERS)}")
    theta0_deg, preact = MANEUVERS[maneuver]
    theta0 = math.radians(theta0_deg)
    preact_duration = PREACT_DURATION_S if preact else 0.0
    hold = {"onoff": 30.0, "mpc_cam30": 30.0, "mpc_cam5": 5.0, "mpc_ekf_cam1": 1.0}[strategy]
    controller: MpcParams | OnOffParams
    if strategy == "onoff":
        controller = OnOffParams(preact_current=preact, preact_duration_s=preact_duration)
    else:
        controller = MpcParams(preact_current=preact, preact_duration_s=preact_duration)
    estimator: EkfParams | CameraOnlyParams
    if strategy == "mpc_ekf_cam1":
        estimator = EkfParams(theta0=theta0)
    else:
        estimator = CameraOnlyParams(theta0=theta0)
    cfg = LoopConfig(
        plant=PlantParams(theta0=theta0),
        camera=CameraParams(hold_rate_hz=hold),
        estimator=estimator,
        controller=controller,
    )
    if theta_ref is not None:
        cfg = retarget(cfg, theta_ref)
    return dataclasses.replace(cfg, **overrides)  # type: ignore[arg-type]


def build_blocks(cfg: LoopConfig) -> dict[str, Block]:
    """Instantiate the blocks of a loop, keyed by role."""
    est: Block = (
        Ekf(cfg.estimator)
        if isinstance(cfg.estimator, EkfParams)
        else CameraOnlyEstimator(cfg.estimator)
    )
    ctl: Block = (
        MpcController(cfg.controller)
        if isinstance(cfg.controller, MpcParams)
        else OnOffController(cfg.controller)
    )
    return {
        "imu": Imu(cfg.imu),
        "camera": Camera(cfg.camera),
        "estimator": est,
        "controller": ctl,
        "driver": CurrentDriver(cfg.driver),
        "plant": Plant(cfg.plant),
    }


def step_loop(blocks: dict[str, Block], t: float, h: float) -> None:
    """One communication step of the loop from ``t`` to ``t + h`` (s), Gauss-Seidel order.

    Sensors sample the plant's outputs at ``t``, then the estimator, the controller, the
    drivers and the plant step, each reading what its source produced at this point.
    """
    plant, drv, imu, cam = blocks["plant"], blocks["driver"], blocks["imu"], blocks["camera"]
    est, ctl = blocks["estimator"], blocks["controller"]
    py = plant.y
    imu.u["omega"], imu.u["f_x"], imu.u["f_z"] = py["omega"], py["f_x"], py["f_z"]
    imu.do_step(t, h)
    cam.u["theta"] = py["theta"]
    cam.do_step(t, h)
    for name in ("gyro", "acc_x", "acc_z"):
        est.u[name] = imu.y[name]
    est.u["imu_sample"] = imu.y["sample"]
    est.u["theta_cam"], est.u["frame"] = cam.y["theta_cam"], cam.y["frame"]
    est.do_step(t, h)
    ctl.u["theta_hat"], ctl.u["omega_hat"] = est.y["theta_hat"], est.y["omega_hat"]
    for j in range(1, 5):
        ctl.u[f"i{j}"] = drv.y[f"i{j}"]
    ctl.do_step(t, h)
    for j in range(1, 5):
        drv.u[f"u{j}"] = ctl.y[f"u{j}"]
    drv.do_step(t, h)
    for j in range(1, 5):
        plant.u[f"i{j}"] = drv.y[f"i{j}"]
    plant.do_step(t, h)


def run_closed_loop(
    cfg: LoopConfig, stop_time: float = 20.0, step: float = 1e-3
) -> dict[str, np.ndarray]:
    """Simulate one loop; returns time series (s, rad, rad/s, A) sampled every ``step``."""
    b = build_blocks(cfg)
    plant, drv, cam, est, ctl = (
        b[k] for k in ("plant", "driver", "camera", "estimator", "controller")
    )
    n = round(stop_time / step)
    names = ("theta", "omega", "theta_hat", "omega_hat", "theta_cam", "i1", "u1")
    out = {k: np.empty(n + 1) for k in ("time", *names)}
    ctl.u["theta_ref"] = cfg.theta_ref

    def record(k: int) -> None:
        out["time"][k] = k * step
        out["theta"][k] = plant.y["theta"]
        out["omega"][k] = plant.y["omega"]
        out["theta_hat"][k] = est.y["theta_hat"]
        out["omega_hat"][k] = est.y["omega_hat"]
        out["theta_cam"][k] = cam.y["theta_cam"]
        out["i1"][k] = drv.y["i1"]
        out["u1"][k] = ctl.y["u1"]

    record(0)
    for k in range(n):
        step_loop(b, k * step, step)
        record(k + 1)
    return out
