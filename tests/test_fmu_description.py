"""The UnitDefinitions of every model description: a BaseUnit wherever one exists."""

from __future__ import annotations

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.fmus.capsule_fmu_description import UNIT_BASE, unit_definitions


def _units_used() -> set[str]:
    """Every Real unit a component's FMU declares (parameters, inputs, outputs)."""
    units: set[str] = set()
    for ct in COMPONENTS.values():
        for f in ct.fmi_parameters():
            if f.type not in ("int", int):
                units.add(str(f.metadata.get("unit") or "1"))
        for port in (*ct.block.INPUTS, *ct.block.OUTPUTS):
            if port.kind != "Integer":
                units.add(port.unit)
    return units


def test_every_unit_with_integer_exponents_has_a_base_unit() -> None:
    # Only a unit with a fractional exponent (a square root) may go without a BaseUnit.
    missing = sorted(u for u in _units_used() if u not in UNIT_BASE and "sqrt" not in u)
    assert missing == []


def test_metre_is_declared_with_its_base_unit() -> None:
    node = unit_definitions(["m"])
    unit = node.find("Unit[@name='m']")
    assert unit is not None
    base = unit.find("BaseUnit")
    assert base is not None and base.attrib == {"m": "1"}
