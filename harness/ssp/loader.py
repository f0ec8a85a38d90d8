"""Load a scenario: read its files, check them against the components' models.

:func:`load_scenario` takes an ``.ssp`` archive (extracted safely into a temporary
folder, for the FMUs) or a source folder, reads it with the one reader
(:func:`capsule_cosim.harness.ssp.reader.read_ssp`) and checks every component,
connector, parameter, step and connection against the variables of its model: the
FMU's (:func:`capsule_cosim.harness.master.read_fmu_variables`) or, for the in-process
backend, the registry's. An FMU must carry a binary for this platform that is a
shared library of this platform's format, and no member too large to extract. Every
``.ssv`` value is checked against its variable's declared range (``min``/``max`` in the
FMU's ``modelDescription.xml``, the parameter's accepted range in process) and a
parameter may be given once per component, so a bad value is refused here, before any
FMU starts. A unit given on a connector or a value must be its variable's (no unit
conversion is done), and a connection must join variables of one unit. The master
annotation's events are checked like the ``.ssv`` values (their variable's type and
range), against the run's span and against what their action may write; a variable
is recorded once. Every bad input stops with one :class:`UserError` naming the file,
the component and the connector or parameter (and the value).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path, PurePosixPath
from typing import Any

from capsule_cosim.harness.master import (
    TimedEvent,
    TimeError,
    UserError,
    Variable,
    format_seconds,
    to_fraction,
)
from capsule_cosim.harness.ssp.archive import safe_extract
from capsule_cosim.harness.ssp.model import (
    ComponentSpec,
    ConnectionSpec,
    ConnectorSpec,
    Scenario,
    TypedValueError,
    parse_typed,
)
from capsule_cosim.harness.ssp.models import model_variables
from capsule_cosim.harness.ssp.reader import MasterAnnotation, SsdComponent, SsdDocument, read_ssp

DEFAULT_START = "0"
DEFAULT_STOP = "20"
DEFAULT_BASE_STEP = "0.001"
"""s, when the SSD has no ``DefaultExperiment`` times or no OSP base step."""


@dataclass
class LoadedScenario:
    """A checked scenario and where its files are.

    Attributes
    ----------
    scenario : Scenario
        The data.
    root : Path
        Folder holding ``SystemStructure.ssd`` (an extraction folder for an archive).
    label : str
        The path the user gave (used in messages).
    variables : dict
        ``component -> {variable -> Variable}`` of each component's model.
    fmus : dict
        ``component -> FMU path`` (empty entries when absent, in-process only).
    """

    scenario: Scenario
    root: Path
    label: str
    variables: dict[str, dict[str, Variable]]
    fmus: dict[str, Path] = field(default_factory=dict)
    _tmp: tempfile.TemporaryDirectory[str] | None = None

    def cleanup(self) -> None:
        """Remove the extraction folder of an archive."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def load_scenario(path: Path | str, backend: str = "fmu") -> LoadedScenario:
    """Read, validate and check a scenario (``.ssp`` archive or source folder).

    Parameters
    ----------
    path : Path or str
        ``<name>.ssp`` or a folder with ``SystemStructure.ssd``.
    backend : {'fmu', 'inprocess'}
        'fmu' needs every FMU (from the archive or the folder); 'inprocess' takes the
        variables of the registry model named by the FMU file's stem.

    Raises
    ------
    UserError
        On any bad input, naming the file, the component and the connector.
    """
    path = Path(path)
    label = str(path)
    tmp: tempfile.TemporaryDirectory[str] | None = None
    if path.is_file():
        tmp = tempfile.TemporaryDirectory(prefix="cosim-ssp-")
        root = Path(tmp.name)
    elif path.is_dir():
        root = path
    else:
        raise UserError(f"file {label}: no such scenario archive or folder")
    try:
        if tmp is not None:
            safe_extract(path, root)
        loaded = _check(read_ssp(path), root, label, backend, is_archive=tmp is not None)
    except Exception:
        if tmp is not None:
            tmp.cleanup()
        raise
    loaded._tmp = tmp
    return loaded


def _fraction(text: str | None, what: str, label: str, positive: bool = True) -> Fraction:
    if text is None:
        raise UserError(f"file {label}: {what}: missing")
    try:
        value = to_fraction(text)
    except TimeError as exc:
        raise UserError(f"file {label}: {what} {text!r} s is not representable: {exc}") from None
    if positive and value <= 0:
        raise UserError(f"file {label}: {what} {text!r} s is not positive")
    return value


def _unit_of(var: Variable) -> str:
    """The variable's unit as a message names it."""
    return "none declared" if var.unit is None else var.unit


def _connectors(
    comp: SsdComponent, where: str, variables: Mapping[str, Variable]
) -> tuple[ConnectorSpec, ...]:
    model = PurePosixPath(comp.source).stem
    out = []
    for k in comp.connectors:
        kw = f"{where}: connector {k.name}"
        if k.name not in variables:
            raise UserError(f"{kw}: model {model} has no variable {k.name!r}")
        var = variables[k.name]
        if k.kind not in ("input", "output"):
            raise UserError(f"{kw}: kind {k.kind!r} is not supported (input or output)")
        if var.causality != k.kind:
            raise UserError(
                f"{kw}: causality mismatch: declared {k.kind} but the model's variable "
                f"is {var.causality}"
            )
        typ = k.type or var.type
        if typ != var.type:
            raise UserError(
                f"{kw}: type mismatch: declared {typ} but the model's variable is {var.type}"
            )
        if typ not in ("Real", "Integer"):
            raise UserError(f"{kw}: type {typ} is not supported (Real or Integer)")
        # The master passes values unconverted, so a connector in another unit than
        # its variable's would carry numbers in the wrong unit.
        if k.unit is not None and k.unit != var.unit:
            raise UserError(f"{kw}: declared in {k.unit}, the variable's unit is {_unit_of(var)}")
        out.append(ConnectorSpec(k.name, k.kind, typ))  # type: ignore[arg-type]
    return tuple(out)


def _parameters(
    comp: SsdComponent, variables: Mapping[str, Variable], backend: str
) -> tuple[tuple[str, Any], ...]:
    model = PurePosixPath(comp.source).stem
    declared = (
        f"the modelDescription.xml of {comp.source}"
        if backend == "fmu"
        else f"the in-process model {model}"
    )
    out: list[tuple[str, Any]] = []
    given: dict[str, str] = {}
    for ssv in comp.parameter_sets:
        for p in ssv.parameters:
            pw = f"file {ssv.label}: component {comp.name}: parameter {p.name}"
            if p.name in given:
                raise UserError(f"{pw}: given again (first in {given[p.name]})")
            given[p.name] = ssv.label
            if p.name not in variables:
                raise UserError(f"{pw}: model {model} has no variable {p.name!r}")
            var = variables[p.name]
            if var.causality == "output":
                raise UserError(f"{pw}: an output cannot be given a value")
            if p.type != var.type and not (p.type == "Integer" and var.type == "Real"):
                article = "an" if var.type[0] in "AEIOU" else "a"
                raise UserError(
                    f"{pw}: type mismatch: {p.type} value for {article} {var.type} variable"
                )
            # The value is handed to the model as written: one in another unit than the
            # variable's would be taken as a number in the variable's unit.
            if p.unit is not None and p.unit != var.unit:
                raise UserError(
                    f"{pw}: value given in {p.unit}, the variable's unit is {_unit_of(var)}"
                )
            if isinstance(p.value, float) and not math.isfinite(p.value):
                raise UserError(f"{pw}: value {p.value} is not finite")
            if isinstance(p.value, (int, float)) and not isinstance(p.value, bool):
                reason = var.range_error(float(p.value))
                if reason is not None:
                    raise UserError(f"{pw}: value {p.text} is {reason} declared by {declared}")
            out.append((p.name, p.value))
    return tuple(out)


def _step(comp: SsdComponent, base: Fraction, label: str, run: Fraction) -> Fraction:
    hint = comp.step_size_hint
    if hint is None:
        return base
    step = _fraction(hint, f"component {comp.name}: StepSizeHint", label)
    if (step / base).denominator != 1:
        raise UserError(
            f"file {label}: component {comp.name}: StepSizeHint {hint} s is not a multiple of "
            f"the base step {format_seconds(base)} s (unrepresentable rate)"
        )
    # A component whose first step ends after the stop time never publishes an
    # output within the run.
    if 0 < run < step:
        raise UserError(
            f"file {label}: component {comp.name}: StepSizeHint {hint} s is longer than the "
            f"run ({format_seconds(run)} s)"
        )
    return step


def _connections(
    doc: SsdDocument,
    by_name: Mapping[str, ComponentSpec],
    variables: Mapping[str, Mapping[str, Variable]],
) -> dict[tuple[str, str], ConnectionSpec]:
    """Each connected input ``(component, connector)`` -> its connection, in order."""
    driven: dict[tuple[str, str], ConnectionSpec] = {}
    for spec in doc.connections:
        cw = f"file {doc.label}: connection {spec}"
        ends = []
        for elem, conn in (
            (spec.start_element, spec.start_connector),
            (spec.end_element, spec.end_connector),
        ):
            if not elem:
                raise UserError(
                    f"{cw}: connections to the system's own connectors are not supported"
                )
            if elem not in by_name:
                raise UserError(f"{cw}: no component {elem!r}")
            found = by_name[elem].connector(conn)
            if found is None:
                raise UserError(
                    f"{cw}: component {elem} has no connector {conn!r} (unknown connector)"
                )
            ends.append(found)
        a, b = ends
        if a.kind != "output" or b.kind != "input":
            raise UserError(
                f"{cw}: causality mismatch: must run from an output to an input "
                f"(component {spec.start_element} connector {a.name} is {a.kind}, "
                f"component {spec.end_element} connector {b.name} is {b.kind})"
            )
        if a.type != b.type:
            raise UserError(
                f"{cw}: type mismatch: component {spec.start_element} connector {a.name} "
                f"is {a.type}, "
                f"component {spec.end_element} connector {b.name} is {b.type}"
            )
        # The master copies values unconverted, so both ends must be in one unit; a
        # variable without a declared unit cannot be compared and is taken as it is.
        ua = variables[spec.start_element][a.name].unit
        ub = variables[spec.end_element][b.name].unit
        if ua is not None and ub is not None and ua != ub:
            raise UserError(
                f"{cw}: unit mismatch: {spec.start_element}.{a.name} is in {ua}, "
                f"{spec.end_element}.{b.name} is in {ub}"
            )
        key = (spec.end_element, spec.end_connector)
        if key in driven:
            raise UserError(
                f"{cw}: component {key[0]} connector {key[1]} is already driven by {driven[key]}"
            )
        driven[key] = spec
    return driven


def _check(
    doc: SsdDocument, root: Path, label: str, backend: str, is_archive: bool
) -> LoadedScenario:
    start_text = DEFAULT_START if doc.start_time is None else doc.start_time
    stop_text = DEFAULT_STOP if doc.stop_time is None else doc.stop_time
    start = _fraction(start_text, "startTime", doc.label, False)
    stop = _fraction(stop_text, "stopTime", doc.label)
    if doc.stop_time is not None and stop <= start:
        raise UserError(
            f"file {doc.label}: DefaultExperiment stopTime {stop_text} s is not after "
            f"its startTime {start_text} s"
        )
    base = _fraction(
        doc.base_step or DEFAULT_BASE_STEP, "FixedStepAlgorithm baseStepSize", doc.label
    )
    components: list[ComponentSpec] = []
    variables: dict[str, dict[str, Variable]] = {}
    fmus: dict[str, Path] = {}
    for comp in doc.components:
        where = f"file {doc.label}: component {comp.name}"
        if comp.name in variables:
            raise UserError(f"{where}: duplicate component name")
        vars_ = model_variables(comp, where, root, backend, is_archive)
        variables[comp.name] = vars_
        if (root / comp.source).is_file():
            fmus[comp.name] = root / comp.source
        connectors = _connectors(comp, where, vars_)
        parameters = _parameters(comp, vars_, backend)
        step = _step(comp, base, doc.label, stop - start)
        components.append(
            ComponentSpec(comp.name, comp.source, step, connectors, parameters, comp.description)
        )

    driven = _connections(doc, {c.name: c for c in components}, variables)
    for c in components:
        bound = {k for k, _ in c.parameters}
        declared = {k.name for k in c.connectors if k.kind == "input"}
        for vname, var in variables[c.name].items():
            if var.causality != "input" or (c.name, vname) in driven or vname in bound:
                continue
            if vname in declared or var.start is None:
                raise UserError(
                    f"file {doc.label}: component {c.name}: connector {vname}: input is neither "
                    "connected nor given a start value"
                )

    events, recorded, record_step = _master(doc.master, doc.label, variables, driven, start, stop)
    scenario = Scenario(
        name=doc.name,
        description=doc.description,
        components=tuple(components),
        connections=tuple(driven.values()),
        base_step=base,
        start_time=start,
        stop_time=stop,
        events=events,
        recorded=recorded,
        record_step=record_step,
    )
    return LoadedScenario(scenario, root, label, variables, fmus)


def _event_value(text: str, var: Variable, where: str) -> float:
    """An event's ``value`` as a number its variable takes (the checks of ``.ssv`` values).

    Raises
    ------
    UserError
        The variable is no Real, Integer or Boolean, the text is not of its type (a
        finite Real, an Integer of 32 bits, a Boolean true/false/1/0) or it lies outside
        its declared range; ``where`` names the event.
    """
    kind = var.type
    if kind not in ("Real", "Integer", "Boolean"):
        raise UserError(f"{where}: {var.name} is a {kind} variable; an event value is a number")
    try:
        number = float(parse_typed(text, kind))
    except TypedValueError as exc:
        raise UserError(f"{where}: value {text!r} {exc}") from None
    reason = var.range_error(number)
    if reason is not None:
        raise UserError(f"{where}: value {text!r} is {reason} declared for {var.name}")
    return number


def _master(
    master: MasterAnnotation | None,
    label: str,
    variables: Mapping[str, Mapping[str, Variable]],
    driven: Mapping[tuple[str, str], ConnectionSpec],
    start: Fraction,
    stop: Fraction,
) -> tuple[tuple[TimedEvent, ...], tuple[str, ...], Fraction]:
    """Timed events, recorded outputs and recording period of the master annotation."""
    if master is None:
        return (), (), Fraction(1, 1000)
    record_step = _fraction(master.record_step, "recordStep", label)
    # A period longer than the run records the start alone.
    if 0 < stop - start < record_step:
        raise UserError(
            f"file {label}: recordStep {master.record_step} s is longer than the run "
            f"({format_seconds(stop - start)} s)"
        )

    def check_var(full: str, what: str) -> tuple[str, str, Variable]:
        comp, _, var = full.partition(".")
        if comp not in variables:
            raise UserError(f"file {label}: {what} {full!r}: no component {comp!r}")
        if var not in variables[comp]:
            raise UserError(
                f"file {label}: {what} {full!r}: component {comp} has no variable {var!r}"
            )
        return comp, var, variables[comp][var]

    recorded: list[str] = []
    for full in master.records:
        _, _, v = check_var(full, "recorded variable")
        if v.causality != "output":
            raise UserError(f"file {label}: recorded variable {full!r} is not an output")
        # results.csv has one column per recorded variable, named by it.
        if full in recorded:
            raise UserError(f"file {label}: {full} is recorded twice")
        recorded.append(full)
    events = []
    for ev in master.events:
        full, action = ev.variable, ev.action
        comp, var, v = check_var(full, "event variable")
        if action not in ("set", "override", "release"):
            raise UserError(f"file {label}: event on {full!r}: unknown action {action!r}")
        t = _fraction(ev.time, f"event on {full!r}: time", label, positive=False)
        if t < start:
            raise UserError(
                f"file {label}: event on {full!r}: time {float(t)} s is before the start"
            )
        at = f"file {label}: event at t = {format_seconds(t)} s"
        # The file's own run never reaches it (a shorter --stop-time drops it instead).
        if t > stop:
            raise UserError(
                f"{at} on {full}: after the stop time ({format_seconds(stop)} s); "
                "it would never happen"
            )
        if action == "set":
            if ev.value is None:
                raise UserError(f"file {label}: event set {full!r}: needs a value")
            if (comp, var) in driven:
                raise UserError(
                    f"file {label}: event set {full!r}: the input is connected; "
                    "use action 'override'"
                )
            if v.causality == "output":
                raise UserError(
                    f"file {label}: event set {full!r}: cannot set an output; use 'override'"
                )
            # FMI 2.0 lets a running slave be given a new value only on an input or a
            # tunable parameter; a fixed one is taken at initialisation alone.
            if v.causality != "input" and not (
                v.causality == "parameter" and v.variability == "tunable"
            ):
                what = (
                    f"a {v.variability or 'fixed'} parameter"
                    if v.causality == "parameter"
                    else f"a {v.causality} variable"
                )
                raise UserError(
                    f"{at} sets {full}, {what} (set writes an unconnected input or a "
                    "tunable parameter)"
                )
        elif v.causality not in ("input", "output") or (
            v.causality == "input" and (comp, var) not in driven
        ):
            raise UserError(
                f"file {label}: event {action} {full!r}: only connected inputs and outputs "
                "can be overridden"
            )
        value = None if ev.value is None else _event_value(ev.value, v, f"{at} {action}s {full}")
        events.append(TimedEvent(t, full, action, value))  # type: ignore[arg-type]
    return tuple(events), tuple(recorded), record_step
