"""The slot interface contract: what an FMU must offer to take a component's place.

The components of a scenario fill slots: plant, driver, imu, camera, estimator,
controller (the ``role`` of the registry's components). A slot's contract is read
from one place, the ports of the registry's components of that role
(``components/registry.py``), under the rules of ``docs/interface.md``: an FMU fits
the slot if it has every port that all of the slot's built-in components share, with
the same causality (input or output), type (Real or Integer) and unit. The Integer
ports are the sample counters (an IMU's ``sample``, a camera's ``frame``, and the
estimator's ``imu_sample`` and ``frame`` inputs): a consumer knows from them that a
sample is new, so a missing one is reported as such. Extra variables are allowed.

A Real variable without a declared unit (plain pythonfmu cannot declare one) is
accepted with a note; a declared unit must be the slot's, by name (``rad``, ``rad/s``,
``m/s2``, ``A``: the names of ``docs/interface.md``).

:func:`slot_component` finds the component filling a slot of a scenario and
:func:`replaced_component` puts another component in its place (``capsule-cosim swap``
and the native-physics scenarios both fill slots through it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from capsule_cosim.components.base import Port
from capsule_cosim.components.registry import COMPONENTS, ComponentType
from capsule_cosim.harness.master import UserError, read_fmu_variables
from capsule_cosim.harness.ssp import ComponentSpec, Scenario
from capsule_cosim.harness.ssp.models import check_fmu_binary

SLOTS: tuple[str, ...] = tuple(dict.fromkeys(c.role for c in COMPONENTS.values()))
"""The slots, in the registry's order."""


@dataclass(frozen=True)
class SlotPort:
    """One variable a slot requires.

    Attributes
    ----------
    name : str
        Variable name.
    causality : {'input', 'output'}
        FMI causality.
    type : {'Real', 'Integer'}
        FMI type.
    unit : str
        Unit of a Real ('' for an Integer).
    description : str
        What it is (from the built-in component's port).
    """

    name: str
    causality: str
    type: str
    unit: str
    description: str

    @property
    def counter(self) -> bool:
        """True for a sample counter (the Integer ports)."""
        return self.type == "Integer"

    def __str__(self) -> str:
        kind = f"{self.type}, {self.unit}" if self.unit else self.type
        return f"{self.causality} {self.name} ({kind})"


def _ports(ctype: ComponentType) -> dict[tuple[str, str], SlotPort]:
    out: dict[tuple[str, str], SlotPort] = {}
    groups: tuple[tuple[str, tuple[Port, ...]], ...] = (
        ("input", ctype.block.INPUTS),
        ("output", ctype.block.OUTPUTS),
    )
    for causality, ports in groups:
        for p in ports:
            unit = "" if p.kind == "Integer" else p.unit
            out[(p.name, causality)] = SlotPort(p.name, causality, p.kind, unit, p.description)
    return out


def slot_members(slot: str) -> list[ComponentType]:
    """The registry's components of ``slot`` (UserError naming the slots if none)."""
    members = [c for c in COMPONENTS.values() if c.role == slot]
    if not members:
        raise UserError(f"unknown slot {slot!r}; slots: {', '.join(SLOTS)}")
    return members


def slot_contract(slot: str) -> tuple[SlotPort, ...]:
    """The ports every built-in component of ``slot`` has, in the first one's order."""
    first, *others = (_ports(c) for c in slot_members(slot))
    return tuple(p for key, p in first.items() if all(key in o for o in others))


def contract_table() -> str:
    """The contracts of every slot as a Markdown table (the one in ``docs/extending.md``)."""

    def cell(ports: list[SlotPort]) -> str:
        return ", ".join(f"`{p.name}` ({p.unit or p.type})" for p in ports)

    lines = ["| slot | inputs | outputs |", "| --- | --- | --- |"]
    for slot in SLOTS:
        ports = slot_contract(slot)
        ins = [p for p in ports if p.causality == "input"]
        outs = [p for p in ports if p.causality == "output"]
        lines.append(f"| {slot} | {cell(ins)} | {cell(outs)} |")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class SlotFit:
    """How an FMU meets a slot's contract.

    Attributes
    ----------
    fmu : Path
        The FMU.
    slot : str
        The slot.
    model : str
        Its model identifier.
    description : str
        Its model description's ``description``.
    checked : tuple of SlotPort
        The contract.
    mismatches : tuple of str
        One line per violation (empty: the FMU fits).
    notes : tuple of str
        Accepted deviations (undeclared units).
    extra : tuple of str
        Inputs and outputs beyond the contract.
    ports : tuple of (str, str, str)
        Every input and output as (name, causality, type).
    parameters : tuple of (str, value)
        Its parameters with their start values (int, float, bool or str by FMI type).
    """

    fmu: Path
    slot: str
    model: str
    description: str
    checked: tuple[SlotPort, ...]
    mismatches: tuple[str, ...]
    notes: tuple[str, ...]
    extra: tuple[str, ...]
    ports: tuple[tuple[str, str, str], ...]
    parameters: tuple[tuple[str, Any], ...]

    @property
    def fits(self) -> bool:
        """True when nothing is missing or mismatched."""
        return not self.mismatches

    def require(self) -> SlotFit:
        """Return self if the FMU fits; else raise UserError with one line per mismatch."""
        if self.mismatches:
            n = len(self.mismatches)
            raise UserError(
                f"FMU {self.fmu} does not fit slot {self.slot} ({n} mismatch{'es' * (n > 1)}):"
                + "".join(f"\n  {m}" for m in self.mismatches)
            )
        return self


def _start(v: Any) -> Any:
    """The start value of a model variable as the Python type of its FMI type."""
    text = v.start
    if v.type == "Real":
        return float(text)
    if v.type in ("Integer", "Enumeration"):
        return int(text)
    if v.type == "Boolean":
        return str(text).lower() in ("true", "1")
    return str(text)


def _unit_check(v: Any, port: SlotPort) -> tuple[str | None, str | None]:
    """(mismatch, note) for the unit of a Real variable against the slot's."""
    declared = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
    if not declared:
        return None, f"{port.name}: no unit declared (the slot's is {port.unit})"
    if declared != port.unit:
        return f"{port.name}: unit {declared}, the slot needs {port.unit}", None
    return None, None


def check_slot(fmu: Path | str, slot: str) -> SlotFit:
    """Check an FMU against the contract of ``slot`` (:func:`slot_contract`).

    Parameters
    ----------
    fmu : Path or str
        The ``.fmu`` file.
    slot : str
        One of :data:`SLOTS`.

    Returns
    -------
    SlotFit
        Mismatches (missing variable or sample counter, wrong causality, type or
        unit), notes and the FMU's parameters; :meth:`SlotFit.require` raises.

    Raises
    ------
    UserError
        If the slot is unknown or the FMU cannot be read.
    """
    fmu = Path(fmu)
    contract = slot_contract(slot)
    if not fmu.is_file():
        raise UserError(f"FMU {fmu}: {'not a file' if fmu.exists() else 'no such file'}")
    try:
        md, _, _ = read_fmu_variables(fmu)
    except Exception as exc:
        raise UserError(f"FMU {fmu}: cannot read its model description: {exc}") from None
    by_name = {v.name: v for v in md.modelVariables}
    bad: list[str] = []
    notes: list[str] = []
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        bad.append(f"not an FMI 2.0 co-simulation FMU (fmiVersion {md.fmiVersion})")
    for port in contract:
        v = by_name.get(port.name)
        if v is None:
            what = "sample counter" if port.counter else "variable"
            bad.append(f"missing {what}: {port}: {port.description}")
            continue
        if v.causality != port.causality:
            bad.append(f"{port.name}: causality {v.causality}, the slot needs {port.causality}")
        if v.type != port.type:
            counter = " (a sample counter)" if port.counter else ""
            bad.append(f"{port.name}: type {v.type}, the slot needs {port.type}{counter}")
        elif port.type == "Real":
            mismatch, note = _unit_check(v, port)
            bad.extend([mismatch] if mismatch else [])
            notes.extend([note] if note else [])
    if md.coSimulation is not None:
        try:  # a binary for another platform fits the slot, but runs elsewhere only
            check_fmu_binary(fmu, str(md.coSimulation.modelIdentifier), "binary", fmu.name)
        except UserError as exc:
            notes.append(f"{str(exc).removeprefix('binary: ')} (it cannot run on this machine)")
    names = {p.name for p in contract}
    extra = tuple(
        v.name
        for v in md.modelVariables
        if v.causality in ("input", "output") and v.name not in names
    )
    params = tuple(
        (v.name, _start(v))
        for v in md.modelVariables
        if v.causality == "parameter" and v.start is not None
    )
    return SlotFit(
        fmu=fmu,
        slot=slot,
        model=md.coSimulation.modelIdentifier if md.coSimulation else md.modelName,
        description=md.description or "",
        checked=contract,
        mismatches=tuple(bad),
        notes=tuple(notes),
        extra=extra,
        ports=tuple(
            (v.name, v.causality, v.type)
            for v in md.modelVariables
            if v.causality in ("input", "output")
        ),
        parameters=params,
    )


def slot_component(s: Scenario, slot: str, label: str) -> ComponentSpec:
    """The component filling ``slot``: the one named so, else the one whose model has that
    role, else the one model outside the registry (a user's FMU, swapped into an instance
    named otherwise) that declares the slot contract's outputs: what the slot gives the
    others (its inputs may be start values, which declare no connector)."""
    named = [c for c in s.components if c.name == slot]
    if named:
        return named[0]
    by_role = [
        c for c in s.components if c.model in COMPONENTS and COMPONENTS[c.model].role == slot
    ]
    if len(by_role) == 1:
        return by_role[0]
    contract = {(p.name, p.causality) for p in slot_contract(slot) if p.causality == "output"}
    by_contract = [
        c
        for c in s.components
        if c.model not in COMPONENTS and contract <= {(k.name, k.kind) for k in c.connectors}
    ]
    if not by_role and len(by_contract) == 1:
        return by_contract[0]
    raise UserError(
        f"file {label}: no component fills slot {slot} "
        f"(components: {', '.join(c.name for c in s.components)})"
    )


def replaced_component(
    s: Scenario, old: ComponentSpec, new: ComponentSpec
) -> tuple[Scenario, list[str]]:
    """``s`` with ``old`` replaced by ``new``; references to connectors ``new`` lacks dropped.

    Returns
    -------
    (Scenario, list of str)
        The new scenario, and one line per connector, connection, event and recorded
        variable dropped with the old component.
    """
    kept = {k.name for k in new.connectors}
    gone = {k.name for k in old.connectors} - kept
    dropped = [f"connector {old.name}.{k}" for k in sorted(gone)]

    def lost(full: str) -> bool:
        comp, _, var = full.partition(".")
        return comp == old.name and var in gone

    connections = []
    for link in s.connections:
        ends = (
            f"{link.start_element}.{link.start_connector}",
            f"{link.end_element}.{link.end_connector}",
        )
        if any(lost(e) for e in ends):
            dropped.append(f"connection {link}")
        else:
            connections.append(link)
    events = tuple(e for e in s.events if not lost(e.variable))
    dropped += [
        f"event {e.action} {e.variable} at {float(e.time)} s" for e in s.events if lost(e.variable)
    ]
    recorded = tuple(v for v in s.recorded if not lost(v))
    dropped += [f"recorded {v}" for v in s.recorded if lost(v)]
    components = tuple(new if c is old else c for c in s.components)
    return replace(
        s, components=components, connections=tuple(connections), events=events, recorded=recorded
    ), dropped


def unconnected_inputs_dropped(s: Scenario, before: Scenario) -> tuple[Scenario, list[str]]:
    """``s`` without the input connectors that a connection of ``before`` drove and none
    of ``s`` drives (the other ends of the connections :func:`replaced_component`
    dropped), unless a start value is given for them: each such input then takes its
    model's start value, as an input no scenario connects does.

    Returns
    -------
    (Scenario, list of str)
        The new scenario, and one line per connector dropped.
    """

    def ends(scenario: Scenario) -> set[tuple[str, str]]:
        return {(c.end_element, c.end_connector) for c in scenario.connections}

    lost = ends(before) - ends(s)
    components, dropped = [], []
    for c in s.components:
        bound = {k for k, _ in c.parameters}
        gone = {
            k.name
            for k in c.connectors
            if k.kind == "input" and (c.name, k.name) in lost and k.name not in bound
        }
        dropped += [f"connector {c.name}.{k}" for k in sorted(gone)]
        connectors = tuple(k for k in c.connectors if k.name not in gone)
        components.append(replace(c, connectors=connectors) if gone else c)
    return replace(s, components=tuple(components)), dropped
