"""The values of a sweep axis from TOML: lists, evenly spaced ranges, seeded random samples.

Helpers of :mod:`capsule_cosim.harness.sweep.spec`; every malformed entry stops with one
:class:`~capsule_cosim.harness.master.UserError` naming the entry (``where``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from capsule_cosim.harness.master import UserError

MAX_CELLS = 1_000_000
"""Largest sweep accepted (a guard against a typo in a range)."""


@dataclass(frozen=True)
class Scaled:
    """A value given relative to the base scenario's start value: ``factor x base``."""

    factor: float


def unknown(table: Mapping[str, Any], known: set[str], where: str) -> None:
    """Refuse a key of ``table`` that is not in ``known``."""
    extra = sorted(set(table) - known)
    if extra:
        raise UserError(f"{where}: unknown key {extra[0]!r} (known: {', '.join(sorted(known))})")


def scalar(value: Any, where: str) -> Any:
    """``value`` if it is a finite number, a boolean or a string."""
    if isinstance(value, float) and not math.isfinite(value):
        raise UserError(f"{where}: value {value} is not finite")
    if not isinstance(value, bool | int | float | str):
        raise UserError(f"{where}: value {value!r} is not a number, boolean or string")
    return value


def value_rows(values: Any, n: int, where: str) -> list[tuple[Any, ...]]:
    """A ``values`` list as rows of ``n`` scalars (a bare scalar is a row of one), no repeats."""
    if not isinstance(values, list) or not values:
        raise UserError(f"{where}: values must be a non-empty list")
    rows = []
    for v in values:
        row = tuple(v) if isinstance(v, list) else (v,)
        if len(row) != n:
            raise UserError(f"{where}: value {v!r} does not give one value per parameter ({n})")
        rows.append(tuple(scalar(x, where) for x in row))
    if len(set(rows)) != len(rows):
        raise UserError(f"{where}: values: a value is listed twice")
    return rows


def number(table: Mapping[str, Any], key: str, where: str) -> float | int:
    """``table[key]``, a finite number."""
    if key not in table:
        raise UserError(f"{where}: missing {key}")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise UserError(f"{where}: {key} {v!r} is not a finite number")
    return v


def positive_int(table: Mapping[str, Any], key: str, where: str) -> int:
    """``table[key]``, a count of values: an integer from 1 to :data:`MAX_CELLS`.

    The bound is checked before the values are made, so that a typo (``num = 1e11``)
    is refused in one line rather than by the memory it would take.
    """
    v = table.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise UserError(f"{where}: {key} {v!r} must be a positive integer")
    if v > MAX_CELLS:
        raise UserError(f"{where}: {key} {v}: at most {MAX_CELLS} values")
    return v


def range_values(raw: Any, where: str) -> list[float | int]:
    """``{start, stop, num}`` (evenly spaced, both ends) or ``{start, stop, step}``."""
    if not isinstance(raw, dict):
        raise UserError(f"{where}: must be a table {{start, stop, num}} or {{start, stop, step}}")
    unknown(raw, {"start", "stop", "num", "step"}, where)
    start, stop = number(raw, "start", where), number(raw, "stop", where)
    if ("num" in raw) == ("step" in raw):
        raise UserError(f"{where}: give exactly one of num or step")
    if stop < start:
        raise UserError(f"{where}: stop {stop} is below start {start}")
    if "num" in raw:
        num = positive_int(raw, "num", where)
        values = [float(v) for v in np.linspace(start, stop, num)]
        if all(isinstance(v, int) for v in (start, stop)) and all(v.is_integer() for v in values):
            return [int(v) for v in values]
        return values
    step = number(raw, "step", where)
    if step <= 0:
        raise UserError(f"{where}: step {step} is not positive")
    a, h = Fraction(str(start)), Fraction(str(step))
    k = int((Fraction(str(stop)) - a) / h)
    if k + 1 > MAX_CELLS:
        raise UserError(f"{where}: {k + 1} values; at most {MAX_CELLS}")
    exact = [a + i * h for i in range(k + 1)]
    if all(isinstance(v, int) for v in (start, stop, step)):
        return [int(v) for v in exact]
    return [float(v) for v in exact]


def random_values(raw: Any, n: int, where: str) -> list[tuple[Any, ...]]:
    """Samples of a uniform or normal distribution, seeded; ``relative``: factors of the base."""
    if not isinstance(raw, dict):
        raise UserError(f"{where}: must be a table")
    keys = {"distribution", "low", "high", "mean", "std", "samples", "seed", "relative"}
    unknown(raw, keys, where)
    samples = positive_int(raw, "samples", where)
    seed = raw.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UserError(f"{where}: seed {seed!r} must be a non-negative integer (it is required)")
    rng = np.random.default_rng(seed)
    dist = raw.get("distribution", "uniform")
    if dist == "uniform":
        low, high = number(raw, "low", where), number(raw, "high", where)
        if not high > low:
            raise UserError(f"{where}: high {high} must exceed low {low}")
        if not math.isfinite(high - low):  # numpy draws only within a finite span
            raise UserError(f"{where}: low {low} and high {high} span more than a float holds")
        draws = rng.uniform(low, high, size=(samples, n))
    elif dist == "normal":
        mean, std = number(raw, "mean", where), number(raw, "std", where)
        if not std > 0:
            raise UserError(f"{where}: std {std} must be positive")
        draws = rng.normal(mean, std, size=(samples, n))
    else:
        raise UserError(f"{where}: distribution {dist!r}: expected uniform or normal")
    relative = raw.get("relative", False)
    if not isinstance(relative, bool):
        raise UserError(f"{where}: relative must be true or false")
    wrap = Scaled if relative else float
    return [tuple(wrap(float(x)) for x in row) for row in draws]
