"""A sweep specification (TOML): the base scenarios, the axes, the seeds, what to collect.

The format is described with an example for each use in ``docs/sweeps.md``. Parsed
with :mod:`tomllib` into frozen dataclasses; every malformed entry stops with one
:class:`~capsule_cosim.harness.master.UserError` naming the file and the entry
(``axes[2] (plant.alpha): ...``). Names of components and variables are checked
against the scenarios later (:mod:`capsule_cosim.harness.sweep.cells`), once they are
loaded.

An axis is a list of points; a point assigns values to one or more *targets*:

* ``scenario``: the base scenario (a paper scenario name, or a ``.ssp`` archive or
  source folder relative to the spec's folder);
* ``component.variable``: a start value of the scenario's ``.ssv`` parameter sets;
* ``event:component.variable`` or ``event:component.variable@t``: the value of the
  scenario's timed event on that variable (at ``t`` s when it has several).

The cells of the sweep are the Cartesian product of the axes, the seeds last.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from capsule_cosim.harness.master import (
    EXCHANGES,
    TimeError,
    UserError,
    format_seconds,
    to_fraction,
)
from capsule_cosim.harness.run.assemble import BACKENDS
from capsule_cosim.harness.ssp.model import FMI_INTEGER_RANGE
from capsule_cosim.harness.sweep.values import (
    MAX_CELLS,
    Scaled,
    positive_int,
    random_values,
    range_values,
    scalar,
    unknown,
    value_rows,
)

SCENARIO = "scenario"
"""The target naming the base scenario."""
EVENT_PREFIX = "event:"
"""Prefix of a target naming a timed event's value."""
SEED_AXIS = "seed"
"""Name of the seeds' axis (and of its label column: the seed pair's number)."""
DEFAULT_SEED_PARAMETERS = ("imu.seed", "camera.seed")
"""The noise seeds of the paper scenarios: the IMU's and the camera's."""
VARIANTS = ("auto", "override", "generate")
"""How a cell's scenario is built: ``override`` sets the start values in the loaded
scenario; ``generate`` rebuilds a paper scenario from its configuration with the values
replaced, so communication steps follow changed rates; ``auto`` generates for paper
scenario names and overrides for scenario files."""
METRICS = (
    "settling_time_s",
    "settled",
    "overshoot_deg",
    "iae_deg_s",
    "peak_current_a",
    "estimate_rms_deg",
    "final_theta_deg",
)
"""Metrics a sweep can collect (those of :func:`capsule_cosim.harness.run.metrics.compute_metrics`)."""


@dataclass(frozen=True)
class Point:
    """One point of an axis.

    Attributes
    ----------
    label : str or int
        The point's label (a case's name, or its number in a list of joint values).
    values : tuple of (str, value)
        ``(target, value)`` pairs; a value is a TOML scalar or a :class:`Scaled`.
    """

    label: str | int
    values: tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class Axis:
    """One axis of the sweep.

    Attributes
    ----------
    name : str
        Name (the target's, for a one-target axis).
    targets : tuple of str
        Every target its points assign.
    points : tuple of Point
        Its points, in order.
    labelled : bool
        The table gets a column ``name`` with the point's label (axes of several
        targets, of cases, and the seeds).
    """

    name: str
    targets: tuple[str, ...]
    points: tuple[Point, ...]
    labelled: bool = False


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep specification.

    Attributes
    ----------
    path : Path
        The spec file (scenario paths are relative to its folder).
    description : str
        One line.
    axes : tuple of Axis
        The scenario axis first, then the ``[[axes]]`` in order, the seeds last.
    stop_time : Fraction or None
        Stop time of every cell, s (None: each scenario's own).
    backend : {'fmu', 'inprocess'}
        Slave backend.
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the master.
    variant : {'auto', 'override', 'generate'}
        How a cell's scenario is built (:data:`VARIANTS`).
    metrics : tuple of str
        Metrics collected (:data:`METRICS`).
    heatmap : tuple of (str, str) or None
        Targets on the x and y axes of the heatmaps (None: the first two numeric axes).
    """

    path: Path
    description: str
    axes: tuple[Axis, ...]
    stop_time: Fraction | None
    backend: str
    exchange: str
    variant: str
    metrics: tuple[str, ...]
    heatmap: tuple[str, str] | None = None

    @property
    def seeds(self) -> Axis | None:
        """The seeds' axis, if the spec has one."""
        return next((a for a in self.axes if a.name == SEED_AXIS), None)

    @property
    def scenarios(self) -> tuple[str, ...]:
        """Every base scenario named, in order of first appearance."""
        out: list[str] = []
        for axis in self.axes:
            for p in axis.points:
                for target, value in p.values:
                    if target == SCENARIO and value not in out:
                        out.append(value)
        return tuple(out)

    def cell_count(self) -> int:
        """Number of cells (the product of the axes' lengths)."""
        return math.prod(len(a.points) for a in self.axes)


TOP_KEYS = {
    "description",
    "scenario",
    "scenarios",
    "stop_time",
    "backend",
    "exchange",
    "variant",
    "metrics",
    "axes",
    "seeds",
    "figures",
}
AXIS_KEYS = {"name", "parameter", "parameters", "event", "at", "values", "range", "random", "cases"}


def load_spec(path: Path | str) -> SweepSpec:
    """Read and check a sweep specification.

    Parameters
    ----------
    path : Path or str
        The ``.toml`` file.

    Raises
    ------
    UserError
        The file is missing, not UTF-8 or not TOML, or an entry is malformed (the
        message names it).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise UserError(f"file {path}: cannot be read: {exc.strerror or exc}") from None
    try:
        # TOML is UTF-8 by definition, whatever the locale's encoding.
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(
            f"file {path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"file {path}: not valid TOML: {exc}") from None
    return spec_from_dict(data, path)


def spec_from_dict(data: Mapping[str, Any], path: Path) -> SweepSpec:
    """A :class:`SweepSpec` from the TOML document's table (``path`` names it in messages)."""
    where = f"file {path}"
    unknown(data, TOP_KEYS, where)
    top = _scenario_axis(data, where)
    axes = [] if top is None else [top]
    raw_axes = data.get("axes", [])
    if not isinstance(raw_axes, list):
        raise UserError(f"{where}: axes must be an array of tables ([[axes]])")
    for i, raw in enumerate(raw_axes):
        axes.append(_axis(raw, f"{where}: axes[{i}]"))
        if axes[-1].name == SEED_AXIS:  # the name marks the [seeds] table's axis
            raise UserError(f"{where}: axes[{i}]: the name {SEED_AXIS!r} is the [seeds] table's")
    if "seeds" in data:
        axes.append(_seeds(data["seeds"], f"{where}: seeds"))
    _check_axes(axes, where)
    stop = None
    if "stop_time" in data:
        stop = _time(data["stop_time"], f"{where}: stop_time")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise UserError(f"{where}: description {description!r} is not a string")
    spec = SweepSpec(
        path=path,
        description=description,
        axes=tuple(axes),
        stop_time=stop,
        backend=_choice(data, "backend", BACKENDS, "fmu", where),
        exchange=_choice(data, "exchange", EXCHANGES, "gauss-seidel", where),
        variant=_choice(data, "variant", VARIANTS, "auto", where),
        metrics=_metrics(data.get("metrics", list(METRICS)), where),
        heatmap=_heatmap(data.get("figures", {}), axes, where),
    )
    if spec.cell_count() > MAX_CELLS:
        raise UserError(f"{where}: {spec.cell_count()} cells; at most {MAX_CELLS} are accepted")
    return spec


def _choice(
    data: Mapping[str, Any], key: str, choices: Sequence[str], default: str, where: str
) -> str:
    value = data.get(key, default)
    if value not in choices:
        raise UserError(f"{where}: {key} {value!r}: expected one of {', '.join(choices)}")
    return str(value)


def _time(value: Any, where: str, positive: bool = True) -> Fraction:
    """A time in s, exact (:func:`capsule_cosim.harness.master.to_fraction`)."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise UserError(f"{where}: {value!r} is not a time in s")
    try:
        t = to_fraction(value)
    except TimeError as exc:
        raise UserError(f"{where}: {exc}") from None
    if t < 0 or (positive and t == 0):
        raise UserError(f"{where}: {value!r} s is not {'positive' if positive else '>= 0'}")
    return t


def _scenario_axis(data: Mapping[str, Any], where: str) -> Axis | None:
    """The axis of ``scenario = NAME`` or ``scenarios = [NAMES]`` (None if neither)."""
    if "scenario" in data and "scenarios" in data:
        raise UserError(f"{where}: give one of scenario = NAME or scenarios = [NAMES], not both")
    if "scenario" not in data and "scenarios" not in data:
        return None
    names = [data["scenario"]] if "scenario" in data else data["scenarios"]
    if not isinstance(names, list) or not names:
        raise UserError(f"{where}: scenarios must be a non-empty list of names")
    for n in names:
        if not isinstance(n, str) or not n:
            raise UserError(f"{where}: scenario {n!r} is not a name or path")
    if len(set(names)) != len(names):
        raise UserError(f"{where}: scenarios: a scenario is listed twice")
    return Axis(SCENARIO, (SCENARIO,), tuple(Point(n, ((SCENARIO, n),)) for n in names))


def _target(text: Any, where: str) -> str:
    """A ``component.variable`` target, checked for its form."""
    if not isinstance(text, str):
        raise UserError(f"{where}: {text!r} is not a component.variable name")
    comp, dot, var = text.partition(".")
    if not dot or not comp or not var or "." in var:
        raise UserError(f"{where}: {text!r}: expected component.variable")
    return text


def _axis_targets(raw: Mapping[str, Any], where: str) -> tuple[str, ...]:
    given = [k for k in ("parameter", "parameters", "event") if k in raw]
    if len(given) != 1:
        raise UserError(f"{where}: give exactly one of parameter, parameters, event or cases")
    if "parameter" in raw:
        return (_target(raw["parameter"], where),)
    if "event" in raw:
        target = EVENT_PREFIX + _target(raw["event"], where)
        if "at" in raw:
            target += f"@{format_seconds(_time(raw['at'], f'{where}: at', positive=False))}"
        return (target,)
    names = raw["parameters"]
    if not isinstance(names, list) or not names:
        raise UserError(f"{where}: parameters must be a non-empty list of component.variable")
    targets = tuple(_target(n, where) for n in names)
    if len(set(targets)) != len(targets):
        raise UserError(f"{where}: parameters: a parameter is listed twice")
    return targets


def _axis(raw: Any, where: str) -> Axis:
    if not isinstance(raw, dict):
        raise UserError(f"{where}: must be a table")
    unknown(raw, AXIS_KEYS, where)
    if "cases" in raw:
        return _cases(raw, where)
    targets = _axis_targets(raw, where)
    name = str(raw.get("name", targets[0] if len(targets) == 1 else ""))
    where = f"{where} ({name or ', '.join(targets)})"
    if not name:
        raise UserError(f"{where}: an axis of several parameters needs a name")
    kinds = [k for k in ("values", "range", "random") if k in raw]
    if len(kinds) != 1:
        raise UserError(f"{where}: give exactly one of values, range or random")
    n = len(targets)
    rows: list[tuple[Any, ...]]
    if "values" in raw:
        rows = value_rows(raw["values"], n, where)
    elif "range" in raw:
        if n != 1:
            raise UserError(f"{where}: a range sets one parameter; use values or random")
        rows = [(v,) for v in range_values(raw["range"], f"{where}: range")]
    else:
        rows = random_values(raw["random"], n, f"{where}: random")
    points = tuple(
        Point(k if "parameters" in raw else _label(row[0]), tuple(zip(targets, row, strict=True)))
        for k, row in enumerate(rows)
    )
    return Axis(name, targets, points, labelled="parameters" in raw)


def _label(value: Any) -> str | int:
    return value.factor if isinstance(value, Scaled) else value


def _seeds(raw: Any, where: str) -> Axis:
    """The seeds' axis: explicit tuples, or ``count`` tuples drawn with ``seed``."""
    if not isinstance(raw, dict):
        raise UserError(f"{where}: must be a table")
    unknown(raw, {"parameters", "values", "count", "seed"}, where)
    names = raw.get("parameters", list(DEFAULT_SEED_PARAMETERS))
    if not isinstance(names, list) or not names:
        raise UserError(f"{where}: parameters must be a non-empty list of component.variable")
    targets = tuple(_target(t, where) for t in names)
    n = len(targets)
    if ("values" in raw) == ("count" in raw):
        raise UserError(f"{where}: give exactly one of values or count (with seed)")
    if "values" in raw:
        rows = value_rows(raw["values"], n, where)
        for row in rows:
            if any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in row):
                raise UserError(f"{where}: seeds must be non-negative integers, got {row!r}")
    else:
        n_seeds = positive_int(raw, "count", where)
        seed = raw.get("seed")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise UserError(f"{where}: seed {seed!r} must be a non-negative integer")
        # every drawn seed is an fmi2Integer (the bound is exclusive)
        drawn = np.random.default_rng(seed).integers(0, FMI_INTEGER_RANGE[1], size=(n_seeds, n))
        rows = [tuple(int(v) for v in row) for row in drawn]
    points = tuple(Point(k, tuple(zip(targets, row, strict=True))) for k, row in enumerate(rows))
    return Axis(SEED_AXIS, targets, points, labelled=True)


def _cases(raw: Mapping[str, Any], where: str) -> Axis:
    """An axis of named cases, each a table of ``target = value`` (``scenario`` too)."""
    extra = set(raw) - {"name", "cases"}
    if extra:
        raise UserError(f"{where}: a cases axis takes only name and cases, not {sorted(extra)[0]}")
    name = raw.get("name")
    if not isinstance(name, str) or not name:
        raise UserError(f"{where}: a cases axis needs a name")
    where = f"{where} ({name})"
    cases = raw["cases"]
    if not isinstance(cases, list) or not cases:
        raise UserError(f"{where}: cases must be a non-empty array of tables")
    points, targets, labels = [], [], set()
    for i, case in enumerate(cases):
        cw = f"{where}: cases[{i}]"
        if not isinstance(case, dict) or not isinstance(case.get("label"), str):
            raise UserError(f"{cw}: must be a table with a label")
        label = case["label"]
        if label in labels:
            raise UserError(f"{cw}: label {label!r} is used twice")
        labels.add(label)
        values = []
        for key, value in case.items():
            if key == "label":
                continue
            if key == SCENARIO and (not isinstance(value, str) or not value):
                raise UserError(f"{cw}: scenario {value!r} is not a name or path")
            target = key if key == SCENARIO else _target(key, cw)
            values.append((target, scalar(value, f"{cw}: {key}")))
            if target not in targets:
                targets.append(target)
        points.append(Point(label, tuple(values)))
    return Axis(name, tuple(targets), tuple(points), labelled=True)


def _check_axes(axes: Sequence[Axis], where: str) -> None:
    """Unique axis names, each target set by one axis, every cell given a scenario."""
    names: set[str] = set()
    owner: dict[str, str] = {}
    for axis in axes:
        if axis.name in names:
            raise UserError(f"{where}: two axes are named {axis.name!r}")
        names.add(axis.name)
        for target in axis.targets:
            if target in owner:
                raise UserError(
                    f"{where}: {target} is set by both {owner[target]!r} and axis {axis.name!r}"
                )
            owner[target] = axis.name
    if not any(all(SCENARIO in dict(p.values) for p in a.points) for a in axes):
        raise UserError(
            f"{where}: no scenario: give scenario = NAME, scenarios = [NAMES], or a "
            "scenario in every case of a cases axis"
        )


def _metrics(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise UserError(f"{where}: metrics must be a non-empty list")
    for m in value:
        if m not in METRICS:
            raise UserError(f"{where}: unknown metric {m!r} (known: {', '.join(METRICS)})")
    return tuple(dict.fromkeys(value))


def _heatmap(figures: Any, axes: Sequence[Axis], where: str) -> tuple[str, str] | None:
    if not isinstance(figures, dict):
        raise UserError(f"{where}: figures must be a table")
    unknown(figures, {"heatmap"}, f"{where}: figures")
    pair = figures.get("heatmap")
    if pair is None:
        return None
    one_target = {a.targets[0]: a for a in axes if len(a.targets) == 1 and not a.labelled}
    if not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]:
        raise UserError(f"{where}: figures.heatmap must name two different axes")
    for t in pair:
        if not isinstance(t, str) or t not in one_target:
            raise UserError(
                f"{where}: figures.heatmap: {t!r} is not a one-parameter axis of this spec"
            )
        if t == SCENARIO or not all(isinstance(p.label, int | float) for p in one_target[t].points):
            raise UserError(f"{where}: figures.heatmap: {t!r} is not an axis of numbers")
    return (pair[0], pair[1])
