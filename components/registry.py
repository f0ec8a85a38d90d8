"""The component catalogue: FMU model name -> (block class, parameter class).

One table used by the FMU adapters (``fmus/``) and by the master's in-process
backend, so a component has the same name, variables and parameters in both.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .base import Block, Parameters
from .controllers import MpcController, OnOffController
from .driver import CurrentDriver
from .estimators import CameraOnlyEstimator, Ekf
from .labview import LabviewLink, LinkParams
from .parameters import (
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
from .sensors import Camera, Imu


@dataclass(frozen=True)
class ComponentType:
    """One kind of component.

    Attributes
    ----------
    name : str
        FMU model name (modelIdentifier) and in-process type name.
    block : type[Block]
        The plain-Python class.
    params : type
        Its frozen parameter dataclass.
    role : str
        Slot in the loop: plant, driver, imu, camera, estimator, controller.
    description : str
        One line for the model description.
    """

    name: str
    block: type[Block]
    params: type
    role: str
    description: str

    def fmi_parameters(self) -> list[dataclasses.Field[Any]]:
        """Parameter fields exposed as FMI parameters (numeric, ``fmi`` metadata true)."""
        return [
            f
            for f in dataclasses.fields(self.params)
            if f.metadata.get("fmi", True) and f.type in ("float", "int", float, int)
        ]

    def make(self, **params: float) -> Block:
        """Instantiate the block with parameters by name (ints are cast for int fields)."""
        kinds = {f.name: f.type for f in dataclasses.fields(self.params)}
        unknown = [k for k in params if k not in kinds]
        if unknown:
            raise KeyError(f"{self.name} has no parameter {unknown[0]!r}")
        values: dict[str, Any] = {}
        for k, v in params.items():
            if kinds[k] in ("int", int):
                if float(v) != int(v):
                    raise ValueError(f"{self.name}.{k} must be an integer, got {v!r}")
                values[k] = int(v)
            elif kinds[k] in ("str", str):
                values[k] = str(v)
            else:
                values[k] = float(v)
        p: Parameters = self.params(**values)
        return self.block(p)  # type: ignore[call-arg]


COMPONENTS: dict[str, ComponentType] = {
    c.name: c
    for c in (
        ComponentType(
            "CapsulePlant", Plant, PlantParams, "plant", "FEA-LUT capsule pitch dynamics"
        ),
        ComponentType(
            "CurrentDriver", CurrentDriver, DriverParams, "driver", "four coil current drivers"
        ),
        ComponentType(
            "Imu", Imu, ImuParams, "imu", "IMU gyro and accelerometer at the capsule centre"
        ),
        ComponentType(
            "Camera", Camera, CameraParams, "camera", "camera pitch observation, sample-and-hold"
        ),
        ComponentType(
            "Ekf", Ekf, EkfParams, "estimator", "EKF fusing IMU and camera on [theta, b_g]"
        ),
        ComponentType(
            "CameraOnlyEstimator",
            CameraOnlyEstimator,
            CameraOnlyParams,
            "estimator",
            "camera-only estimator",
        ),
        ComponentType(
            "MpcController", MpcController, MpcParams, "controller", "constrained LTV MPC on OSQP"
        ),
        ComponentType(
            "OnOffController",
            OnOffController,
            OnOffParams,
            "controller",
            "on-off baseline with pre-actuation",
        ),
        ComponentType(
            "LabviewLink",
            LabviewLink,
            LinkParams,
            "controller",
            "TCP/IP link to the LabVIEW MPC on PC 2 (paper II-D)",
        ),
    )
}
