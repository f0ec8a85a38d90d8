"""The cells of a sweep: the base scenarios loaded, every assignment checked, the grid expanded.

Runs where the sweep is started (the client): each base scenario is resolved (a paper
scenario name through :func:`capsule_cosim.harness.scenarios.resolve.resolve`, which
builds what is missing), loaded once to check every target of every cell against its
components' models, and packed into bytes (:class:`Payload`) that the workers extract.
A cell is one whole run; its key, a digest of its scenario and values, identifies it
across reruns of the sweep.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import math
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from capsule_cosim.harness.master import TimedEvent, UserError, Variable, to_fraction
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, paper_scenario
from capsule_cosim.harness.scenarios.resolve import KNOWN_NAMES, resolve
from capsule_cosim.harness.ssp import Scenario, load_scenario
from capsule_cosim.harness.ssp.archive import write_folder
from capsule_cosim.harness.ssp.model import ParamValue, integer_out_of_range, not_of_type
from capsule_cosim.harness.sweep.spec import EVENT_PREFIX, SCENARIO, SweepSpec
from capsule_cosim.harness.sweep.values import Scaled
from capsule_cosim.harness.workspace import log_stderr

COLUMN_TYPES = {"Real": "float64", "Integer": "int64", "Boolean": "bool", "String": "string"}
"""Table column type of a variable of each FMI type."""
RUN_COLUMNS = (
    ("status", "string"),
    ("error", "string"),
    ("wall_time_s", "float64"),
    ("cell_time_s", "float64"),
    ("sim_time_s", "float64"),
    ("worker", "string"),
)
"""Columns every row ends with: 'ok' or 'failed', the error, the simulation loop's wall
time, the whole cell's wall time (load, run, metrics), the simulated time reached (s),
and the worker that ran it."""


@dataclass(frozen=True)
class Payload:
    """A scenario as bytes: the ``.ssp`` archive, or a zip of the source folder.

    Attributes
    ----------
    digest : str
        SHA-256 of ``data`` (the workers' extraction folders are keyed by it).
    data : bytes
        The zip.
    """

    digest: str
    data: bytes


@dataclass(frozen=True)
class Timing:
    """When a scenario runs: what its stop time is checked against.

    Attributes
    ----------
    start_time, stop_time : Fraction
        ``DefaultExperiment``, s.
    base_step : Fraction
        Base step of the master, s.
    steps : tuple of Fraction
        Communication step of each component, s.
    """

    start_time: Fraction
    stop_time: Fraction
    base_step: Fraction
    steps: tuple[Fraction, ...]

    @classmethod
    def of(cls, scenario: Scenario) -> Timing:
        """The timing of ``scenario``."""
        return cls(
            scenario.start_time,
            scenario.stop_time,
            scenario.base_step,
            tuple(c.step for c in scenario.components),
        )


@dataclass(frozen=True)
class Base:
    """A base scenario, loaded where the sweep starts.

    Attributes
    ----------
    name : str
        As the spec names it.
    source : Path
        The archive or folder it resolved to.
    paper : bool
        A paper scenario name (its variants can be generated from its configuration).
    variables : dict
        ``component -> {variable -> Variable}`` of the components' models.
    parameters : dict
        ``component -> {variable -> start value}`` from the ``.ssv`` files.
    events : tuple of TimedEvent
        The scenario's timed events.
    generated : dict
        ``component -> parameter names`` of the generated paper scenario (empty if not paper).
    connected : dict
        ``component.variable -> source`` of every connected input (set at every step).
    payload : Payload
        What the workers receive.
    timing : Timing
        Its start and stop times and its steps.
    scenario : Scenario
        The scenario as loaded (its overridden variants' steps are checked from it).
    """

    name: str
    source: Path
    paper: bool
    variables: Mapping[str, Mapping[str, Variable]]
    parameters: Mapping[str, Mapping[str, ParamValue]]
    events: tuple[TimedEvent, ...]
    generated: Mapping[str, frozenset[str]]
    connected: Mapping[str, str]
    payload: Payload
    timing: Timing
    scenario: Scenario


@dataclass(frozen=True)
class Cell:
    """One run of the sweep.

    Attributes
    ----------
    key : str
        Digest of the scenario and the values (stable across reruns).
    scenario : str
        Base scenario, as the spec names it.
    mode : {'override', 'generate'}
        How the worker builds the cell's scenario.
    labels : tuple of (str, str or int)
        ``(axis, label)`` of the labelled axes.
    values : tuple of (str, value)
        ``(target, value)``, typed, relative values resolved.
    """

    key: str
    scenario: str
    mode: str
    labels: tuple[tuple[str, str | int], ...]
    values: tuple[tuple[str, ParamValue], ...]

    def identification(self) -> dict[str, Any]:
        """The row's leading columns: cell, scenario, labels and values."""
        return {"cell": self.key, SCENARIO: self.scenario, **dict(self.labels), **dict(self.values)}


def _zip_folder(folder: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        write_folder(zf, folder)
    return buf.getvalue()


def _source(name: str, spec: SweepSpec, log: Callable[[str], None]) -> tuple[Path, bool]:
    """(archive or folder, is a paper scenario) of a scenario the spec names."""
    path = Path(name) if Path(name).is_absolute() else spec.path.parent / name
    if name in KNOWN_NAMES:  # a name, whatever lies beside the spec; ./NAME is a path
        return resolve(name, spec.backend, log), name in SCENARIO_NAMES
    if not path.exists():
        raise UserError(
            f"file {spec.path}: scenario {name!r} is neither a scenario name "
            f"({', '.join(KNOWN_NAMES)}) nor an archive or folder ({path} does not exist)"
        )
    return path, False


def prepare_bases(spec: SweepSpec, log: Callable[[str], None] = log_stderr) -> dict[str, Base]:
    """Resolve, load and pack every base scenario of ``spec``.

    Raises
    ------
    UserError
        A scenario that does not resolve or load, or ``variant = 'generate'`` on a file.
    """
    bases = {}
    for name in spec.scenarios:
        source, paper = _source(name, spec, log)
        if spec.variant == "generate" and not paper:
            raise UserError(
                f"file {spec.path}: variant 'generate' needs paper scenario names, "
                f"and {name!r} is a file; use variant 'override'"
            )
        loaded = load_scenario(source, backend=spec.backend)
        try:
            s = loaded.scenario
            variables = {c: dict(v) for c, v in loaded.variables.items()}
            parameters = {c.name: dict(c.parameters) for c in s.components}
            events = s.events
            connected = {
                f"{c.end_element}.{c.end_connector}": f"{c.start_element}.{c.start_connector}"
                for c in s.connections
            }
            timing = Timing.of(s)
        finally:
            loaded.cleanup()
        data = source.read_bytes() if source.is_file() else _zip_folder(source)
        generated = {}
        if paper:
            generated = {
                c.name: frozenset(k for k, _ in c.parameters)
                for c in paper_scenario(name).components
            }
        bases[name] = Base(
            name,
            source,
            paper,
            variables,
            parameters,
            events,
            generated,
            connected,
            Payload(hashlib.sha256(data).hexdigest(), data),
            timing,
            s,
        )
    return bases


def typed(value: Any, kind: str, where: str) -> ParamValue:
    """``value`` (from TOML) as a value of an FMI variable of type ``kind``."""
    if kind == "Real" and isinstance(value, int | float) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise UserError(f"{where}: value {value} is not finite")
        return float(value)
    if kind in ("Integer", "Enumeration"):
        integer = None
        if isinstance(value, int) and not isinstance(value, bool):
            integer = value
        elif isinstance(value, float) and value.is_integer():
            integer = int(value)
        if integer is not None:
            outside = integer_out_of_range(integer)
            if outside:
                raise UserError(f"{where}: value {value!r} {outside}")
            return integer
    if (kind == "Boolean" and isinstance(value, bool)) or (
        kind == "String" and isinstance(value, str)
    ):
        return value
    raise UserError(f"{where}: value {value!r} {not_of_type(kind)}")


def find_event(events: Sequence[TimedEvent], target: str, where: str) -> int:
    """Index in ``events`` of the event that ``event:component.variable[@t]`` names."""
    variable, _, at = target[len(EVENT_PREFIX) :].partition("@")
    found = [
        i
        for i, e in enumerate(events)
        if e.variable == variable and (not at or Fraction(e.time) == to_fraction(at))
    ]
    if not found:
        when = f" at {at} s" if at else ""
        raise UserError(f"{where}: the scenario has no timed event on {variable}{when}")
    if len(found) > 1:
        raise UserError(
            f"{where}: the scenario has {len(found)} events on {variable}; give at = TIME"
        )
    if events[found[0]].value is None:
        raise UserError(f"{where}: the event on {variable} carries no value")
    return found[0]


def check_value(base: Base, mode: str, target: str, value: Any, where: str) -> ParamValue:
    """The typed value a cell gives ``target`` of ``base`` (relative values resolved).

    Raises
    ------
    UserError
        Unknown component or variable, an output or a connected input, a value of the
        wrong type, a relative
        value of a variable without a start value, or, for a generated variant, a
        variable the paper scenario does not set.
    """
    if target.startswith(EVENT_PREFIX):
        event = base.events[find_event(base.events, target, where)]
        if isinstance(value, Scaled):
            return float(value.factor * float(event.value or 0.0))
        return typed(value, "Real", where)
    comp, _, var = target.partition(".")
    if comp not in base.variables:
        known = ", ".join(base.variables)
        raise UserError(f"{where}: no component {comp!r} (components: {known})")
    if var not in base.variables[comp]:
        raise UserError(f"{where}: component {comp} has no variable {var!r}")
    v = base.variables[comp][var]
    if v.causality == "output":
        raise UserError(f"{where}: {target} is an output and cannot be given a value")
    if target in base.connected:
        raise UserError(
            f"{where}: {target} is an input connected from {base.connected[target]}, "
            "which sets it at every step"
        )
    if mode == "generate" and var not in base.generated.get(comp, ()):
        raise UserError(
            f"{where}: {target} is not a parameter the paper scenario sets; "
            "use variant = 'override' to set any start value"
        )
    if isinstance(value, Scaled):
        start = base.parameters.get(comp, {}).get(var, v.start)
        if isinstance(start, bool) or not isinstance(start, int | float):
            raise UserError(f"{where}: {target} has no numeric start value to scale")
        value = value.factor * float(start)
    return typed(value, v.type, where)


def cell_mode(spec: SweepSpec, base: Base) -> str:
    """'generate' or 'override' for cells of ``base`` (``variant = 'auto'``: by its kind)."""
    if spec.variant == "auto":
        return "generate" if base.paper else "override"
    return spec.variant


def cell_key(scenario: str, values: Sequence[tuple[str, ParamValue]]) -> str:
    """Digest identifying a cell: its scenario and its sorted, typed values."""
    text = json.dumps([scenario, sorted([t, type(v).__name__, v] for t, v in values)])
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def expand(spec: SweepSpec, bases: Mapping[str, Base]) -> list[Cell]:
    """Every cell of ``spec``, in grid order (the last axis varies fastest).

    Raises
    ------
    UserError
        A value a cell cannot take (the message names the axis and the scenario).
    """
    cells, seen = [], set()
    checked: dict[tuple[str, str, str], ParamValue] = {}
    for combo in itertools.product(*(a.points for a in spec.axes)):
        merged = dict(kv for p in combo for kv in p.values)
        name = merged.pop(SCENARIO)
        base = bases[name]
        mode = cell_mode(spec, base)
        values = []
        for target, raw in merged.items():
            memo = (name, target, repr(raw))
            if memo not in checked:
                axis = next(a.name for a in spec.axes if target in a.targets)
                where = f"file {spec.path}: axis {axis!r}, scenario {name}"
                checked[memo] = check_value(base, mode, target, raw, where)
            values.append((target, checked[memo]))
        labels = tuple(
            (a.name, p.label) for a, p in zip(spec.axes, combo, strict=True) if a.labelled
        )
        key = cell_key(name, values)
        if key in seen:
            raise UserError(f"file {spec.path}: two cells run the same scenario and values")
        seen.add(key)
        cells.append(Cell(key, name, mode, labels, tuple(values)))
    return cells


def columns(spec: SweepSpec, bases: Mapping[str, Base]) -> list[tuple[str, str]]:
    """The table's ``(column, type)`` in order: cell, scenario, labels, values, metrics, run.

    Raises
    ------
    UserError
        An axis name that clashes with another column.
    """
    out = [("cell", "string"), (SCENARIO, "string")]
    for a in spec.axes:
        if a.labelled:
            numbered = all(isinstance(p.label, int) for p in a.points)
            out.append((a.name, "int64" if numbered else "string"))
    for a in spec.axes:
        for target in a.targets:
            if target == SCENARIO:
                continue
            kind = "float64"
            if not target.startswith(EVENT_PREFIX):
                comp, _, var = target.partition(".")
                for b in bases.values():
                    if var in b.variables.get(comp, {}):
                        kind = COLUMN_TYPES.get(b.variables[comp][var].type, "string")
                        break
            out.append((target, kind))
    out += [(m, "bool" if m == "settled" else "float64") for m in spec.metrics]
    out += list(RUN_COLUMNS)
    names = [n for n, _ in out]
    clash = next((n for n in names if names.count(n) > 1), None)
    if clash is not None:
        raise UserError(f"file {spec.path}: axis name {clash!r} is also another column's name")
    return out
