"""What every FMU's model description encodes the same way: units, values, structure.

SI base-unit exponents and display units, the text of a start value or bound, and the
model structure (no direct feedthrough; initial outputs depend on the parameters only),
and the one rule both kinds apply to the time of an fmi2DoStep. One encoding for the Python FMUs' descriptions (:mod:`fmus.capsule_fmu_adapter`) and the
native FMUs' (``harness/fmu/native/description.py``). Inside an FMU this module is stored
beside the adapter as ``resources/capsule_fmu_description_<bundle hash>.py``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from xml.etree.ElementTree import Element, SubElement

DEG_PER_RAD = 180.0 / math.pi

UNIT_BASE: dict[str, dict[str, int]] = {
    "1": {},
    "rad": {"rad": 1},
    "rad2": {"rad": 2},
    "rad/s": {"rad": 1, "s": -1},
    "rad2/s2": {"rad": 2, "s": -2},
    "m": {"m": 1},
    "m/s2": {"m": 1, "s": -2},
    "A": {"A": 1},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "H": {"kg": 1, "m": 2, "s": -2, "A": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "1/rad2": {"rad": -2},
    "s2/rad2": {"s": 2, "rad": -2},
    "1/A2": {"A": -2},
}
"""SI base-unit exponents of the units used by the components (FMI 2.0 BaseUnit).

A unit missing here (e.g. ``rad/s/sqrt(s)``, not integer exponents) is declared
without a BaseUnit, which FMI 2.0 allows.
"""

DISPLAY_UNITS: dict[str, tuple[str, float]] = {"rad": ("deg", DEG_PER_RAD)}
"""unit -> (display unit, factor): display value = factor * value."""

STEP_START_TOLERANCE = 1e-9
"""Relative tolerance (1) on where an fmi2DoStep starts: at the instance's time, the
start time of fmi2SetupExperiment or the end of its last step, within
``STEP_START_TOLERANCE * max(1 s, |time|)``. A host that keeps time as a float sum or as
integer ticks lands within a few ulps of it; a step that starts elsewhere (a host that
skipped or repeated a step without restoring an FMU state) is refused, as an invalid
step, because the components' sample instants and states follow the instance's own
time."""


def step_starts_at(t: float, time: float) -> bool:
    """True when a step from ``t`` (s) starts at the instance's ``time`` (s)."""
    return abs(t - time) <= STEP_START_TOLERANCE * max(1.0, abs(time))


@dataclasses.dataclass(frozen=True)
class VarInfo:
    """What the model description needs about one registered variable.

    Attributes
    ----------
    name, kind, unit, causality : str
        Variable name, 'Real' or 'Integer', unit ('' for Integer), FMI causality.
    display_unit : str or None
        Display unit.
    low, high : float or None
        Accepted range of a parameter (``min``/``max``; an exclusive bound is given as
        ``min`` too, the Block refuses the bound itself at initialization).
    """

    name: str
    kind: str
    unit: str
    causality: str
    display_unit: str | None
    low: float | None = None
    high: float | None = None


def display_unit(unit: str) -> str | None:
    """The display unit of ``unit`` (None: it has none)."""
    shown = DISPLAY_UNITS.get(unit)
    return None if shown is None else shown[0]


def unit_definitions(units: Iterable[str]) -> Element:
    """The ``UnitDefinitions`` element of ``units`` (sorted, each once): each with its
    BaseUnit where its exponents are integers, and its DisplayUnit if it has one."""
    node = Element("UnitDefinitions")
    for unit in sorted(set(units)):
        u = SubElement(node, "Unit", name=unit)
        base = UNIT_BASE.get(unit)
        if base is not None:
            SubElement(u, "BaseUnit", {k: str(e) for k, e in base.items()})
        if unit in DISPLAY_UNITS:
            name, factor = DISPLAY_UNITS[unit]
            SubElement(u, "DisplayUnit", name=name, factor=repr(factor))
    return node


def value_text(kind: str, value: float) -> str:
    """The text of a start value or a bound of a variable of type ``kind``: an Integer's
    digits, or the shortest text that reads back as the same double (``repr``: up to 17
    significant digits, where 16 can round 0.17453292519943295 to 0.1745329251994329)."""
    return str(int(value)) if kind == "Integer" else repr(float(value))


def range_attributes(kind: str, low: float | None, high: float | None) -> dict[str, str]:
    """``min``/``max`` of the accepted range (None: unbounded). FMI 2.0 has no exclusive
    bound: one the component refuses itself (a rate above 0) is declared as ``min``, and
    the FMU refuses the bound at initialization."""
    return {
        attr: value_text(kind, bound)
        for attr, bound in (("min", low), ("max", high))
        if bound is not None
    }


def model_structure(structure: Element, causalities: Sequence[str]) -> None:
    """Fill ``ModelStructure`` for variables of these causalities (in value-reference
    order): every output without direct feedthrough (it changes only in doStep), and as
    an InitialUnknown depending on every parameter."""
    outs = [str(i + 1) for i, c in enumerate(causalities) if c == "output"]
    params = " ".join(str(i + 1) for i, c in enumerate(causalities) if c == "parameter")
    out_node = SubElement(structure, "Outputs")
    for index in outs:
        SubElement(out_node, "Unknown", index=index, dependencies="")
    init_node = SubElement(structure, "InitialUnknowns")
    for index in outs:
        SubElement(init_node, "Unknown", index=index, dependencies=params)
