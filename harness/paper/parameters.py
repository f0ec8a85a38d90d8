"""The parameter set of the eight paper scenarios, as the report's tables.

One table per parameter class and role (plant, driver, IMU, camera, estimator,
controller), each row the parameter's name, value, unit (rad values also in deg),
description and source, from :meth:`capsule_cosim.components.base.Parameters.describe`
and, for the geometry dataclasses, from their numpydoc ``Parameters`` sections. A value
that differs between scenarios is listed with the scenarios using it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from typing import Any

from capsule_cosim.components.base import Parameters
from capsule_cosim.components.closed_loop import MANEUVERS, STRATEGIES, paper_config

ROLES = ("plant", "driver", "imu", "camera", "estimator", "controller")
"""The components of a scenario, in the order of the tables."""

Row = tuple[str, str, str, str, str]
"""(name, value, unit, description, source) of one parameter."""


def _fmt_value(value: Any, unit: str) -> str:
    """A parameter value for the table (rad also in deg)."""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = f"{value:.6g}"
        if unit == "rad" and value != 0.0:
            text += f" ({math.degrees(value):.4g} deg)"
        return text
    if value == "":
        return "(empty)"
    return str(value)


def _doc_entries(cls: type) -> dict[str, str]:
    """``name -> description`` from a numpydoc ``Parameters`` section."""
    doc = (cls.__doc__ or "").splitlines()
    out: dict[str, str] = {}
    current: list[str] = []
    in_params = False
    for line in doc:
        s = line.strip()
        if s == "Parameters":
            in_params = True
            continue
        if not in_params or set(s) == {"-"}:
            continue
        if line.startswith("    ") and not line.startswith("        ") and " : " in s:
            current = [n.strip() for n in s.split(" : ")[0].split(",")]
            for n in current:
                out[n] = ""
        elif s and current:
            for n in current:
                out[n] = (out[n] + " " + s).strip()
    return out


def _describe(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any, str, str, str]]:
    """(name, value, unit, description, source) of a parameter set, geometry expanded."""
    if isinstance(obj, Parameters):
        items: Iterator[tuple[str, Any, str, str, str]] = obj.describe()
    else:
        docs = _doc_entries(type(obj))
        where = f"components/geometry.py, {type(obj).__name__}"
        items = (
            (f.name, getattr(obj, f.name), "", docs.get(f.name, ""), where)
            for f in dataclasses.fields(obj)
        )
    for name, value, unit, desc, source in items:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from _describe(value, f"{prefix}{name}.")
        else:
            yield (f"{prefix}{name}", value, unit, desc, source)


def parameter_tables() -> list[tuple[str, list[Row]]]:
    """The parameter set of the eight scenarios, one table per parameter class.

    A value that differs between scenarios is listed with the scenarios using it.

    Returns
    -------
    list
        (title, rows) with rows (name, value, unit, description, source).
    """
    groups: dict[tuple[str, str], dict[str, Any]] = {}
    for s in STRATEGIES:
        for m in MANEUVERS:
            cfg = paper_config(s, m)
            for role in ROLES:
                obj = getattr(cfg, role)
                groups.setdefault((role, type(obj).__name__), {})[f"{s}_{m}"] = obj
            groups.setdefault(("controller", "target"), {})[f"{s}_{m}"] = cfg
    order = sorted(groups, key=lambda k: (ROLES.index(k[0]), k[1] == "target"))
    tables = []
    for role, cls in order:
        by_scenario = groups[(role, cls)]
        rows: dict[str, tuple[str, str, str, dict[str, list[str]]]] = {}
        for scen, obj in by_scenario.items():
            described: Iterator[tuple[str, Any, str, str, str]]
            if cls == "target":
                described = iter(
                    [
                        (
                            "theta_ref",
                            obj.theta_ref,
                            "rad",
                            "target pitch",
                            "paper IV-B: 30 deg",
                        )
                    ]
                )
            else:
                described = _describe(obj)
            for name, value, unit, desc, source in described:
                text = _fmt_value(value, unit)
                entry = rows.setdefault(name, (unit, desc, source, {}))
                entry[3].setdefault(text, []).append(scen)
        title = f"{role}: {cls}" if cls != "target" else "controller: target"
        out = []
        for name, (unit, desc, source, values) in rows.items():
            if len(values) == 1:
                value_text = next(iter(values))
            else:
                value_text = "; ".join(
                    f"{v} ({_scenario_set(scens, list(by_scenario))})"
                    for v, scens in values.items()
                )
            out.append((name, value_text, unit, desc, source))
        tables.append((f"{title} (used by {_scenario_set(list(by_scenario), None)})", out))
    return tables


def _scenario_set(scens: Sequence[str], universe: Sequence[str] | None) -> str:
    """Compact description of a set of scenario names."""
    everything = [f"{s}_{m}" for s in STRATEGIES for m in MANEUVERS]
    pool = list(universe) if universe is not None else everything
    chosen = set(scens)
    if chosen == set(pool) and universe is None and chosen == set(everything):
        return "all scenarios"
    if chosen == set(pool):
        return "all its scenarios"
    strategies = [s for s in STRATEGIES if {x for x in pool if x.startswith(s + "_")} <= chosen]
    strategies = [s for s in strategies if any(x.startswith(s + "_") for x in pool)]
    maneuvers = [m for m in MANEUVERS if {x for x in pool if x.endswith("_" + m)} <= chosen]
    maneuvers = [m for m in maneuvers if any(x.endswith("_" + m) for x in pool)]
    covered = {x for x in pool if any(x.startswith(s + "_") for s in strategies)}
    covered |= {x for x in pool if any(x.endswith("_" + m) for m in maneuvers)}
    if covered == chosen and (strategies or maneuvers):
        return ", ".join([*strategies, *(f"all {m}" for m in maneuvers)])
    return ", ".join(scens)
