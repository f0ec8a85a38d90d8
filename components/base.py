"""Common interface of the capsule components: ports, parameters, sample clocks.

A :class:`Block` is a plain-Python component with named inputs ``u`` and outputs ``y``
(``dict[str, float]``). The caller sets inputs, calls :meth:`Block.do_step` to advance
from ``t`` to ``t + h`` with the inputs held (zero-order hold), then reads the
outputs, which then describe time ``t + h``. This is the FMI 2.0 co-simulation step
contract, so an FMU adapter only copies variables in and out.

Sampled blocks keep their own clock (:class:`SampleClock`): a block of rate r acts
at exactly ``k / r`` s (computed from the integer k, never accumulated), at the
instants that fall in ``[t, t + h)``, on the inputs held over that step. Hence the
same block gives the same sample sequence whether it is stepped every 1 ms or once
per period. A sensor whose samples reach their consumer after a latency keeps them in
flight and hands them over with :func:`deliver`.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np

TIME_EPS = 1e-9
"""Tolerance (s) when comparing a sample instant with a communication point."""
V = TypeVar("V")


@dataclass(frozen=True)
class Port:
    """One input or output variable.

    Parameters
    ----------
    name : str
        Variable name (the FMI interface contract).
    unit : str
        SI unit ('rad', 'rad/s', 'm/s2', 'A', '1', ...).
    description : str
        What the variable is, in the paper's vocabulary.
    start : float
        Start (initial) value.
    kind : {'Real', 'Integer'}
        Variable type.
    display_unit : str or None
        Display unit (angles in 'deg').
    """

    name: str
    unit: str
    description: str
    start: float = 0.0
    kind: Literal["Real", "Integer"] = "Real"
    display_unit: str | None = None


def parameter(
    default: Any,
    unit: str,
    description: str,
    source: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    fmi: bool = True,
    tunable: bool = False,
) -> Any:
    """A dataclass field carrying unit, description, source and accepted range.

    ``low_open`` makes the lower bound exclusive (``value > low``). ``fmi=False``
    hides the field from FMU parameter lists (structural settings such as a table path).
    ``tunable`` lets the running Block take a new value between steps
    (:meth:`Block.tune`; FMI 2.0 variability 'tunable', else 'fixed').
    """
    return dataclasses.field(
        default=default,
        metadata={
            "unit": unit,
            "description": description,
            "source": source,
            "low": low,
            "high": high,
            "low_open": low_open,
            "fmi": fmi,
            "tunable": tunable,
        },
    )


def variability(meta: Mapping[str, Any]) -> str:
    """FMI 2.0 variability of a parameter of this metadata: 'tunable' or 'fixed'."""
    return "tunable" if meta.get("tunable") else "fixed"


def unit_label(meta: dict[str, Any]) -> str:
    """The unit of a parameter's metadata as printed after a value ("" for the unitless "1")."""
    unit = str(meta.get("unit", ""))
    return "" if unit == "1" else unit


def accepted_range(meta: dict[str, Any]) -> str:
    """Human-readable accepted range of a parameter's metadata."""
    low, high = meta.get("low"), meta.get("high")
    lo = "" if low is None else (f"> {low}" if meta.get("low_open") else f">= {low}")
    hi = "" if high is None else f"<= {high}"
    return " and ".join(p for p in (lo, hi) if p) or "any finite value"


class Parameters:
    """Mixin for frozen parameter dataclasses: validates every numeric field's range.

    A value out of range, NaN or infinite raises ``ValueError`` naming the class, the
    parameter, the value and the accepted range.
    """

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            meta = dict(f.metadata)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                continue
            low, high = meta.get("low"), meta.get("high")
            bad = not math.isfinite(value)
            if not bad and low is not None:
                bad = value <= low if meta.get("low_open") else value < low
            if not bad and high is not None:
                bad = value > high
            if bad:
                raise ValueError(
                    f"{type(self).__name__}.{f.name} = {value!r} {unit_label(meta)}".rstrip()
                    + f" is out of range: accepted {accepted_range(meta)}"
                )

    def describe(self) -> Iterator[tuple[str, Any, str, str, str]]:
        """Yield (name, value, unit, description, source) for every parameter."""
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            meta = f.metadata
            yield (
                f.name,
                getattr(self, f.name),
                meta.get("unit", ""),
                meta.get("description", ""),
                meta.get("source", ""),
            )


class SampleClock:
    """Exact sample instants ``k / rate`` (s), k = 0, 1, 2, ...

    Parameters
    ----------
    rate_hz : float
        Sample rate r, Hz (> 0).
    phase_s : float
        Instant of sample 0, s.
    """

    def __init__(self, rate_hz: float, phase_s: float = 0.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"SampleClock: rate must be a finite positive number, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self.phase_s = float(phase_s)
        self.k = 0

    def instant(self, k: int) -> float:
        """Time of sample k, s."""
        return self.phase_s + k / self.rate_hz

    def pending(self, t: float, h: float) -> bool:
        """Would :meth:`due` yield an instant for the step ``[t, t + h)``?"""
        return self.instant(self.k) < t + h - TIME_EPS

    def due(self, t: float, h: float) -> Iterator[float]:
        """Yield the sample instants in ``[t, t + h)`` not yet taken, advancing the clock.

        Instants before ``t`` that were skipped (a step that jumped over them) are
        taken too, so no sample is lost.
        """
        end = t + h - TIME_EPS
        while self.instant(self.k) < end:
            yield self.instant(self.k)
            self.k += 1

    def reset(self) -> None:
        """Back to sample 0."""
        self.k = 0


class JitteredClock(SampleClock):
    """Sample instants whose spacing is drawn uniformly from ``[1/rate, 1/rate + jitter]``.

    A controller whose loop time varies (the paper's 100-150 ms per QP iteration) is
    modelled by periods drawn from a seeded generator, so a run is reproducible.

    Parameters
    ----------
    rate_hz : float
        Nominal rate r, Hz: the shortest period is 1/r.
    jitter_s : float
        Width of the period's uniform distribution, s (>= 0).
    seed : int
        Seed of the generator.
    phase_s : float
        Instant of sample 0, s.
    """

    def __init__(self, rate_hz: float, jitter_s: float, seed: int, phase_s: float = 0.0) -> None:
        super().__init__(rate_hz, phase_s)
        self.jitter_s = float(jitter_s)
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Back to sample 0, with the generator re-seeded."""
        self.k = 0
        self._rng = np.random.default_rng(self.seed)
        self._times = [self.phase_s]

    def instant(self, k: int) -> float:
        while len(self._times) <= k:
            period = 1.0 / self.rate_hz + self._rng.uniform(0.0, self.jitter_s)
            self._times.append(self._times[-1] + period)
        return self._times[k]


def deliver(pipeline: deque[tuple[float, V]], t: float) -> Iterator[V]:
    """Pop, oldest first, the values in flight whose delivery time is at or before ``t``.

    ``pipeline`` holds ``(delivery time, value)`` in time order. A sensor calls this in
    its step ``[t, t + h)`` and publishes what it yields: a value due at ``t_d`` thus
    appears at the first communication point at or after ``t_d``, where the consumers
    that step after the sensor (Gauss-Seidel) and sample at that point read it. The
    delivery instant does not depend on the sensor's step size; a value due inside a
    step waits for the next point, never reaching a consumer before it is due.
    """
    while delivery_due(pipeline, t):
        yield pipeline.popleft()[1]


def delivery_due(pipeline: deque[tuple[float, V]], t: float) -> bool:
    """Is a value in flight due at or before ``t`` (would :func:`deliver` yield one)?"""
    return bool(pipeline) and pipeline[0][0] <= t + TIME_EPS


class Block(ABC):
    """A component with named inputs and outputs and an FMI-like step.

    Subclasses declare ``INPUTS`` and ``OUTPUTS`` and implement :meth:`_step`.
    """

    INPUTS: ClassVar[tuple[Port, ...]] = ()
    OUTPUTS: ClassVar[tuple[Port, ...]] = ()
    SAMPLE_RATE_ATTR: ClassVar[str | None] = None
    """Name of the parameter holding the block's own sample rate, if it is sampled."""

    def __init__(self) -> None:
        self.u: dict[str, float] = {p.name: float(p.start) for p in self.INPUTS}
        self.y: dict[str, float] = {p.name: float(p.start) for p in self.OUTPUTS}

    @classmethod
    def port(cls, name: str) -> Port:
        """The input or output port called ``name``."""
        for p in (*cls.INPUTS, *cls.OUTPUTS):
            if p.name == name:
                return p
        raise KeyError(f"{cls.__name__} has no port {name!r}")

    def set_inputs(self, **values: float) -> None:
        """Set inputs by name (unknown names raise KeyError)."""
        for name, value in values.items():
            if name not in self.u:
                raise KeyError(f"{type(self).__name__} has no input {name!r}")
            self.u[name] = float(value)

    def check_start(self, t: float) -> None:  # noqa: B027 (a hook; most Blocks accept any)
        """Refuse start values of the inputs that no step could accept (ValueError).

        Called once the start values are set, at initialisation, so that a bad value
        known before the run stops its set-up; a Block without such inputs accepts any.
        """

    def check_inputs(self, t: float) -> None:
        """Raise ValueError if an input is NaN or infinite, naming it and the time."""
        for name, value in self.u.items():
            if not math.isfinite(value):
                raise ValueError(
                    f"{type(self).__name__}: input {name} = {value!r} at t = {t:.6f} s is not finite"
                )

    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` (s) with the inputs held; outputs then at ``t + h``."""
        # One sum in the common case: a NaN or an infinity among t, h and the inputs
        # makes it non-finite (so may finite values that overflow: then checked one by one).
        if not (h > 0 and math.isfinite(t + h + sum(self.u.values()))):
            if not (math.isfinite(t) and math.isfinite(h) and h > 0):
                raise ValueError(f"{type(self).__name__}: invalid step t = {t!r} s, h = {h!r} s")
            self.check_inputs(t)
        self._step(t, h)

    def tune(self, name: str, value: Any) -> None:
        """Give the tunable parameter ``name`` a new value between steps.

        Raises ValueError for a parameter that is not tunable, or a value out of its
        accepted range (the parameters are checked as at construction); the Block then
        keeps the old value.
        """
        # read and set by name: each Block types its own ``params``, the base declares none
        params: Any = getattr(self, "params", None)
        fields = {f.name: f for f in dataclasses.fields(params)} if params is not None else {}
        if name not in fields or not fields[name].metadata.get("tunable"):
            raise ValueError(f"{type(self).__name__}: parameter {name} is not tunable")
        setattr(self, "params", dataclasses.replace(params, **{name: value}))  # noqa: B010
        self.retuned(name)

    def retuned(self, name: str) -> None:  # noqa: B027 (a hook for Blocks with tunables)
        """Take the new value of the tunable parameter ``name`` into the running state."""

    @abstractmethod
    def _step(self, t: float, h: float) -> None:
        """Advance the block; inputs are finite."""

    @abstractmethod
    def reset(self) -> None:
        """Back to the initial state (t = 0)."""
