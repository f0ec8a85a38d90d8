"""The units of every FMU's model description: SI base-unit exponents and display units.

One encoding for the Python FMUs' descriptions (:mod:`fmus.capsule_fmu_adapter`) and the
native FMUs' (``harness/fmu/native/description.py``). Inside an FMU this module is stored
beside the adapter as ``resources/capsule_fmu_units_<bundle hash>.py``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from xml.etree.ElementTree import Element, SubElement

DEG_PER_RAD = 180.0 / math.pi

UNIT_BASE: dict[str, dict[str, int]] = {
    "1": {},
    "rad": {"rad": 1},
    "rad2": {"rad": 2},
    "rad/s": {"rad": 1, "s": -1},
    "rad2/s2": {"rad": 2, "s": -2},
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
