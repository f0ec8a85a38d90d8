"""Exact rational time for the master: periods as fractions, time as integer ticks.

Every communication step, event time and recording period is a :class:`fractions.Fraction`
of seconds. The execution picks a base tick (the greatest common divisor of all of
them) and counts integer ticks, so a 30 Hz slave's k-th communication point is
exactly ``k / 30`` s however long the run: nothing is accumulated in floating point.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from fractions import Fraction

MAX_DENOMINATOR = 10**6
"""Largest denominator accepted when a decimal time is read back as a rational."""
REL_TOLERANCE = 1e-14
"""A decimal is the rational p/q (q <= MAX_DENOMINATOR) if it is within this relative error."""


class TimeError(ValueError):
    """A time that is not finite, not positive where required, or not a simple rational."""


def to_fraction(value: str | float | int | Fraction) -> Fraction:
    """The exact rational a time or rate written in decimal stands for.

    ``"0.001"`` is 1/1000; ``"0.03333333333333333"`` (a double's repr of 1/30) is 1/30.

    Parameters
    ----------
    value : str, float, int or Fraction
        Time in s (or any quantity) in decimal or exact form.

    Returns
    -------
    Fraction
        p/q with q <= :data:`MAX_DENOMINATOR`.

    Raises
    ------
    TimeError
        If the value is not a finite number or no such p/q lies within
        :data:`REL_TOLERANCE` (relative) of it.
    """
    if isinstance(value, Fraction):
        exact = value
    else:
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise TimeError(f"{value!r} is not a number") from None
        if not math.isfinite(f):
            raise TimeError(f"{value!r} is not finite")
        exact = Fraction(str(value).strip()) if isinstance(value, str) else Fraction(f)
    if exact.denominator <= MAX_DENOMINATOR:
        return exact
    approx = exact.limit_denominator(MAX_DENOMINATOR)
    if abs(approx - exact) <= REL_TOLERANCE * max(abs(exact), Fraction(1, MAX_DENOMINATOR)):
        return approx
    raise TimeError(
        f"{value!r} is not a rational p/q with q <= {MAX_DENOMINATOR} "
        f"(nearest {approx} differs by {float(abs(approx - exact)):.3g})"
    )


def rate_to_period(rate_hz: float | Fraction) -> Fraction:
    """Exact period 1/rate, s, of a rate in Hz (see :func:`to_fraction`)."""
    r = to_fraction(rate_hz)
    if r <= 0 < rate_hz:  # a positive rate read as 0: finer than the rationals allow
        raise TimeError(
            f"rate {rate_hz!r} Hz is below the resolution of the time base, 1/{MAX_DENOMINATOR} Hz"
        )
    if r <= 0:
        raise TimeError(f"rate {rate_hz!r} Hz is not positive")
    return 1 / r


def format_seconds(t: Fraction) -> str:
    """Decimal text of a time, s: exact when the denominator is 2^a 5^b, else a double's repr."""
    den = t.denominator
    for p in (2, 5):
        while den % p == 0:
            den //= p
    if den == 1:
        text = f"{float(t):.15f}".rstrip("0")
        if Fraction(text) == t:
            return text + "0" if text.endswith(".") else text
    return repr(float(t))


def gcd(values: Iterable[Fraction]) -> Fraction:
    """Greatest common divisor of positive rationals (the largest d with every v/d integer)."""
    out = Fraction(0)
    for v in values:
        if v <= 0:
            raise TimeError(f"gcd of a non-positive value {v}")
        num = math.gcd(out.numerator * v.denominator, v.numerator * out.denominator)
        out = Fraction(num, out.denominator * v.denominator)
    if out == 0:
        raise TimeError("gcd of no values")
    return out


class TimeBase:
    """Integer ticks of a base step.

    Parameters
    ----------
    base : Fraction
        Length of one tick, s (> 0).
    """

    def __init__(self, base: Fraction) -> None:
        if base <= 0:
            raise TimeError(f"base step {base} s is not positive")
        self.base = base
        self._num = base.numerator
        self._den = base.denominator

    def ticks(self, t: Fraction, what: str = "time") -> int:
        """Number of ticks in ``t`` (must be an exact multiple of the base)."""
        q = t / self.base
        if q.denominator != 1:
            raise TimeError(
                f"{what} {format_seconds(t)} s is not a multiple of the base step "
                f"{format_seconds(self.base)} s"
            )
        return int(q)

    def seconds(self, tick: int) -> float:
        """Time of a tick, s, correctly rounded (``tick * num / den`` in exact integers)."""
        return tick * self._num / self._den

    def exact(self, tick: int) -> Fraction:
        """Time of a tick as an exact fraction, s."""
        return tick * self.base


CYCLE_TICKS_LIMIT = 1 << 16
"""Longest hyperperiod (ticks) whose schedule is tabulated once and replayed."""


def communication_points(
    periods: Sequence[int], start: int, stop: int
) -> Iterator[tuple[int, tuple[int, ...]]]:
    """The multi-rate schedule: ``(tick, participants due)`` in time order.

    Participant i is due at ``start + k * periods[i]`` for k = 0, 1, ... while the tick is
    below ``stop``; several due at one tick are listed in index order (the execution
    order). Computed from integers only, so it never drifts. The schedule repeats
    every hyperperiod (the lcm of the periods): one hyperperiod is tabulated and
    replayed when it is at most :data:`CYCLE_TICKS_LIMIT` ticks long.

    Parameters
    ----------
    periods : sequence of int
        Period of each participant in ticks (> 0).
    start, stop : int
        Ticks of the first communication point and of the end (exclusive).
    """
    if any(p <= 0 for p in periods):
        raise TimeError(f"periods must be positive ticks, got {list(periods)}")
    hyper = math.lcm(*periods) if periods else 0
    if not periods or hyper > CYCLE_TICKS_LIMIT:
        yield from _points(periods, start, stop)
        return
    cycle = list(_points(periods, 0, hyper))
    base = start
    while True:
        for offset, due in cycle:
            t = base + offset
            if t >= stop:
                return
            yield t, due
        base += hyper


def _points(periods: Sequence[int], start: int, stop: int) -> Iterator[tuple[int, tuple[int, ...]]]:
    """:func:`communication_points` computed tick by tick."""
    nxt = [start] * len(periods)
    n = len(periods)
    while True:
        t = min(nxt) if nxt else stop
        if t >= stop:
            return
        due = tuple(i for i in range(n) if nxt[i] == t)
        for i in due:
            nxt[i] += periods[i]
        yield t, due
