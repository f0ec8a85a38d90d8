"""The closed loops the lifted model analyses: :class:`LoopCase` and the paper's MPC cases.

A :class:`LoopCase` holds the parameters of every block of one loop of
:func:`components.closed_loop.run_closed_loop` (as its ``LoopConfig`` does) and the
communication step of the simulation being modelled.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from capsule_cosim.components.closed_loop import LoopConfig, operating_pattern, paper_config
from capsule_cosim.components.dynamics import PitchModel
from capsule_cosim.components.parameters import (
    THETA_REF,
    CameraOnlyParams,
    CameraParams,
    DriverParams,
    EkfParams,
    ImuParams,
    MpcParams,
    PlantParams,
)
from capsule_cosim.harness.analysis.linearise import pattern_mode, plant_model

COMM_STEP_S = 1e-3
"""Communication step of :func:`components.closed_loop.run_closed_loop`, s."""
ESTIMATORS = ("camera_only", "ekf")
"""Estimator names: :class:`CameraOnlyParams` and :class:`EkfParams`."""
PAPER_CASES = {
    "mpc_cam30": "camera-only, camera 30 Hz (paper case B)",
    "mpc_cam5": "camera-only, camera 5 Hz (paper case C)",
    "mpc_ekf_cam1": "EKF, camera 1 Hz (paper case D)",
}
"""The paper's MPC cases (IV-B): strategy name -> description."""


@dataclass(frozen=True)
class LoopCase:
    """One closed loop to analyse (parameters of every block, as in ``LoopConfig``).

    Attributes
    ----------
    mpc : MpcParams
        Controller (rate_hz = 1/T_s, delay, weights).
    camera : CameraParams
        Camera (frame_rate_hz, hold_rate_hz, latency_s).
    estimator : CameraOnlyParams or EkfParams
        Estimator; its type selects camera-only or EKF.
    imu : ImuParams
        IMU (rate_hz).
    plant : PlantParams
        Plant.
    driver : DriverParams
        Driver (tau_c).
    theta_ref : float
        Reference and linearisation pitch theta_ref, rad.
    step : float
        Communication step of the simulation being modelled, s.
    """

    mpc: MpcParams = field(default_factory=MpcParams)
    camera: CameraParams = field(default_factory=CameraParams)
    estimator: CameraOnlyParams | EkfParams = field(default_factory=CameraOnlyParams)
    imu: ImuParams = field(default_factory=ImuParams)
    plant: PlantParams = field(default_factory=PlantParams)
    driver: DriverParams = field(default_factory=DriverParams)
    theta_ref: float = THETA_REF
    step: float = COMM_STEP_S

    @property
    def estimator_name(self) -> str:
        """ "ekf" or "camera_only"."""
        return "ekf" if isinstance(self.estimator, EkfParams) else "camera_only"

    @property
    def mode(self) -> str:
        """Excitation mode of the MPC's pattern ("diagonal" or "vertical")."""
        return pattern_mode(self.mpc.pattern)

    def pitch_model(self) -> PitchModel:
        """The plant's :class:`PitchModel` (its parameters, driver and pattern); with
        ``pattern = 2``, the pattern the controller holds theta_ref with
        (:func:`components.closed_loop.operating_pattern`)."""
        model = plant_model(self.mode, self.plant, self.driver)
        if self.mpc.pattern != 2:
            return model
        return replace(model, pattern=operating_pattern(self.mpc, self.theta_ref))

    @classmethod
    def from_loop_config(cls, cfg: LoopConfig, step: float = COMM_STEP_S) -> LoopCase:
        """From a :class:`components.closed_loop.LoopConfig` (MPC strategies only)."""
        if not isinstance(cfg.controller, MpcParams):
            raise ValueError("linear loop analysis needs the MPC controller")
        return cls(
            mpc=cfg.controller,
            camera=cfg.camera,
            estimator=cfg.estimator,
            imu=cfg.imu,
            plant=cfg.plant,
            driver=cfg.driver,
            theta_ref=cfg.theta_ref,
            step=step,
        )


def paper_case(strategy: str, **overrides: Any) -> LoopCase:
    """The paper's case (``mpc_cam30``, ``mpc_cam5``, ``mpc_ekf_cam1``) with defaults.

    Parameters
    ----------
    strategy : str
        One of :data:`PAPER_CASES`.
    **overrides
        :class:`LoopCase` fields to replace; ``theta_ref`` retargets the loop
        (:func:`components.closed_loop.retarget`).
    """
    theta_ref = overrides.pop("theta_ref", None)  # the estimator's notch follows the target
    cfg = paper_config(strategy, "0to30", theta_ref=theta_ref)
    return replace(LoopCase.from_loop_config(cfg), **overrides)
