"""The component catalogue: FMU model name -> (block class, parameter class).

One table used by the FMU adapters (``fmus/``) and by the master's in-process
backend, so a component has the same name, variables and parameters in both.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .base import Block, Parameters, variability

Loader = Callable[[], tuple[type[Block], type]]
"""Imports a component's module on first use: (block class, parameter class)."""


@dataclass(frozen=True)
class ComponentType:
    """One kind of component.

    The component's module is imported when its classes are first asked for, so an FMU
    (or a process) that runs one component imports only that component's dependencies.

    Attributes
    ----------
    name : str
        FMU model name (modelIdentifier) and in-process type name.
    load : Loader
        Returns the block class and its frozen parameter dataclass (:attr:`block`,
        :attr:`params`).
    role : str
        Slot in the loop: plant, driver, imu, camera, estimator, controller.
    description : str
        One line for the model description.
    """

    name: str
    load: Loader
    role: str
    description: str

    @property
    def block(self) -> type[Block]:
        """The plain-Python class."""
        return self.load()[0]

    @property
    def params(self) -> type:
        """Its frozen parameter dataclass."""
        return self.load()[1]

    @classmethod
    def from_block(cls, block: Any, name: str, role: str = "") -> ComponentType:
        """The entry of a Block class outside the catalogue (a user's component).

        Like the catalogue's blocks, the class must subclass :class:`Block`, implement its
        abstract methods and take a frozen :class:`Parameters` dataclass as its
        constructor's first argument (``def __init__(self, params: MyParams | None = None)``).
        The description is the first line of its docstring.

        Raises
        ------
        TypeError
            One line saying what the class lacks.
        """
        label = getattr(block, "__name__", repr(block))
        if not (isinstance(block, type) and issubclass(block, Block)):
            raise TypeError(f"{label} is not a subclass of capsule_cosim.components.base.Block")
        if inspect.isabstract(block):
            raise TypeError(f"{label} does not implement {', '.join(block.__abstractmethods__)}")
        need = f"{label}.__init__ must take a frozen Parameters dataclass as its first argument"
        try:
            hints = typing.get_type_hints(block.__init__)
            args = list(inspect.signature(block.__init__).parameters)[1:]
        except (NameError, TypeError, ValueError) as exc:
            raise TypeError(f"{need}: {exc}") from None
        hint = hints.get(args[0]) if args else None
        params = next((c for c in typing.get_args(hint) or (hint,) if isinstance(c, type)), None)
        if not (params is not None and issubclass(params, Parameters)):
            raise TypeError(need)
        if not (dataclasses.is_dataclass(params) and params.__dataclass_params__.frozen):  # type: ignore[attr-defined]
            raise TypeError(f"{need}: {params.__name__} is not a frozen dataclass")
        doc = (block.__doc__ or "").strip().splitlines()
        classes = (block, params)
        return cls(name, lambda: classes, role, doc[0].strip() if doc else name)

    def fmi_parameters(self) -> list[dataclasses.Field[Any]]:
        """Parameter fields exposed as FMI parameters (numeric, ``fmi`` metadata true)."""
        return [
            f
            for f in dataclasses.fields(self.params)
            if f.metadata.get("fmi", True) and f.type in ("float", "int", float, int)
        ]

    @staticmethod
    def variability(f: dataclasses.Field[Any]) -> str:
        """FMI 2.0 variability of a parameter field: 'tunable' or 'fixed'."""
        return variability(f.metadata)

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


# One loader per module; the relative imports inside them are what an FMU bundles.
@functools.cache
def _plant() -> tuple[type[Block], type]:
    from .parameters import PlantParams
    from .plant import Plant

    return Plant, PlantParams


@functools.cache
def _driver() -> tuple[type[Block], type]:
    from .driver import CurrentDriver
    from .parameters import DriverParams

    return CurrentDriver, DriverParams


@functools.cache
def _imu() -> tuple[type[Block], type]:
    from .parameters import ImuParams
    from .sensors import Imu

    return Imu, ImuParams


@functools.cache
def _camera() -> tuple[type[Block], type]:
    from .parameters import CameraParams
    from .sensors import Camera

    return Camera, CameraParams


@functools.cache
def _ekf() -> tuple[type[Block], type]:
    from .estimators import Ekf
    from .parameters import EkfParams

    return Ekf, EkfParams


@functools.cache
def _camera_only() -> tuple[type[Block], type]:
    from .estimators import CameraOnlyEstimator
    from .parameters import CameraOnlyParams

    return CameraOnlyEstimator, CameraOnlyParams


@functools.cache
def _mpc() -> tuple[type[Block], type]:
    from .controllers import MpcController
    from .parameters import MpcParams

    return MpcController, MpcParams


@functools.cache
def _onoff() -> tuple[type[Block], type]:
    from .controllers import OnOffController
    from .parameters import OnOffParams

    return OnOffController, OnOffParams


@functools.cache
def _link() -> tuple[type[Block], type]:
    from .labview import LabviewLink, LinkParams

    return LabviewLink, LinkParams


COMPONENTS: dict[str, ComponentType] = {
    c.name: c
    for c in (
        ComponentType("CapsulePlant", _plant, "plant", "FEA-LUT capsule pitch dynamics"),
        ComponentType("CurrentDriver", _driver, "driver", "four coil current drivers"),
        ComponentType("Imu", _imu, "imu", "IMU gyro and accelerometer at the capsule centre"),
        ComponentType("Camera", _camera, "camera", "camera pitch observation, sample-and-hold"),
        ComponentType("Ekf", _ekf, "estimator", "EKF fusing IMU and camera on [theta, b_g]"),
        ComponentType("CameraOnlyEstimator", _camera_only, "estimator", "camera-only estimator"),
        ComponentType("MpcController", _mpc, "controller", "constrained LTV MPC, exact QP solves"),
        ComponentType(
            "OnOffController", _onoff, "controller", "on-off baseline with pre-actuation"
        ),
        ComponentType(
            "LabviewLink",
            _link,
            "controller",
            "TCP/IP link to the LabVIEW MPC on PC 2 (paper II-E)",
        ),
    )
}
