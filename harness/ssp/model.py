"""A scenario as data: components, connections, steps, parameters, events, recording.

This is what an SSP archive (``SystemStructure.ssd`` plus ``.ssv`` parameter sets,
see :mod:`capsule_cosim.harness.ssp.reader`, :mod:`capsule_cosim.harness.ssp.writer` and
``docs/scenarios.md``) is read into and written from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import PurePosixPath
from typing import Literal

from capsule_cosim.harness.master.manipulators import TimedEvent

ParamValue = float | int | str | bool

FMI_INTEGER_RANGE = (-(2**31), 2**31 - 1)
"""The values an fmi2Integer (a 32-bit int) holds, inclusive."""


def integer_out_of_range(value: int) -> str | None:
    """Why ``value`` is no fmi2Integer (a phrase naming the range), or None if it is one."""
    lo, hi = FMI_INTEGER_RANGE
    return None if lo <= value <= hi else f"is outside an FMI Integer's range [{lo}, {hi}]"


def not_of_type(kind: str) -> str:
    """The phrase for a value that is no ``kind`` (an SSP/FMI type name): "is not an
    Integer", "is not a Real"."""
    return f"is not {'an' if kind[:1] in 'AEIOU' else 'a'} {kind}"


class TypedValueError(ValueError):
    """A value's text that its FMI type refuses.

    ``reason`` is 'type' (not of the type), 'finite' (NaN or infinite) or 'range' (an
    Integer beyond 32 bits); the message is the phrase that follows the value.
    """

    def __init__(self, reason: str, phrase: str) -> None:
        super().__init__(phrase)
        self.reason = reason


def parse_typed(text: str, kind: str) -> float | int | bool:
    """``text`` as a value of the FMI ``kind``, by the rules of every value given as text.

    A Real is finite, an Integer (or Enumeration) is a whole number within 32 bits, a
    Boolean is true/false/1/0; Python's digit grouping (``1_0``) is no number, as in an
    ``.ssv`` file.

    Parameters
    ----------
    text : str
        The value as written (surrounding blanks ignored).
    kind : {'Real', 'Integer', 'Enumeration', 'Boolean'}
        The variable's FMI type.

    Raises
    ------
    TypedValueError
        Naming why the text is no such value.
    """
    v = text.strip()
    if kind == "Boolean":
        if v.lower() not in ("true", "false", "1", "0"):
            raise TypedValueError("type", not_of_type(kind))
        return v.lower() in ("true", "1")
    try:
        if "_" in v:
            raise ValueError(v)
        number = float(v)
    except ValueError:
        raise TypedValueError("type", not_of_type(kind)) from None
    if not math.isfinite(number):
        raise TypedValueError("finite", "is not finite")
    if kind == "Real":
        return number
    if not number.is_integer():
        raise TypedValueError("type", not_of_type(kind))
    integer = int(v) if v.lstrip("+-").isdigit() else int(number)
    outside = integer_out_of_range(integer)
    if outside:
        raise TypedValueError("range", outside)
    return integer


@dataclass(frozen=True)
class ConnectorSpec:
    """A connector of a component: one FMU variable exposed in the SSD.

    Attributes
    ----------
    name : str
        Variable name.
    kind : {'input', 'output'}
        SSD connector kind.
    type : {'Real', 'Integer'}
        SSC type element.
    """

    name: str
    kind: Literal["input", "output"]
    type: Literal["Real", "Integer"] = "Real"


@dataclass(frozen=True)
class ComponentSpec:
    """One component instance.

    Attributes
    ----------
    name : str
        Instance name (unique in the system).
    source : str
        Archive member of its FMU, e.g. ``resources/CapsulePlant.fmu``.
    step : Fraction
        Communication step size, s (the OSP ``StepSizeHint``).
    connectors : tuple of ConnectorSpec
        Declared connectors.
    parameters : tuple of (str, value)
        Start values from its ``.ssv`` (parameters and unconnected inputs).
    description : str
        One line.
    """

    name: str
    source: str
    step: Fraction
    connectors: tuple[ConnectorSpec, ...]
    parameters: tuple[tuple[str, ParamValue], ...] = ()
    description: str = ""

    @property
    def model(self) -> str:
        """Model name: the FMU file's stem (``CapsulePlant`` for ``resources/CapsulePlant.fmu``)."""
        return PurePosixPath(self.source).stem

    @property
    def ssv_member(self) -> str:
        """Archive member of its parameter set."""
        return f"resources/{self.name}.ssv"

    def connector(self, name: str) -> ConnectorSpec | None:
        """The connector called ``name``, if declared."""
        return next((c for c in self.connectors if c.name == name), None)

    def parameter(self, name: str, default: ParamValue | None = None) -> ParamValue | None:
        """Start value of ``name`` from the parameter set, or ``default``."""
        return next((v for k, v in self.parameters if k == name), default)


@dataclass(frozen=True)
class ConnectionSpec:
    """``start_element.start_connector -> end_element.end_connector``."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str

    def __str__(self) -> str:
        return (
            f"{self.start_element}.{self.start_connector} -> "
            f"{self.end_element}.{self.end_connector}"
        )


@dataclass(frozen=True)
class Scenario:
    """A whole co-simulation.

    Attributes
    ----------
    name : str
        Scenario name (SSD ``name``).
    description : str
        One line.
    components : tuple of ComponentSpec
        In execution order (the Gauss-Seidel order along the signal chain).
    connections : tuple of ConnectionSpec
        The data flow.
    base_step : Fraction
        OSP ``FixedStepAlgorithm/@baseStepSize``, s.
    start_time, stop_time : Fraction
        ``DefaultExperiment``, s.
    events : tuple of TimedEvent
        Timed events (master annotation).
    recorded : tuple of str
        ``component.output`` names recorded.
    record_step : Fraction
        Recording period, s.
    """

    name: str
    description: str
    components: tuple[ComponentSpec, ...]
    connections: tuple[ConnectionSpec, ...]
    base_step: Fraction
    start_time: Fraction = Fraction(0)
    stop_time: Fraction = Fraction(20)
    events: tuple[TimedEvent, ...] = ()
    recorded: tuple[str, ...] = ()
    record_step: Fraction = Fraction(1, 1000)

    def component(self, name: str) -> ComponentSpec:
        """The component called ``name`` (KeyError if none)."""
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)
