"""Manipulators: act on the execution at chosen instants (libcosim's manipulators).

:class:`ScheduledEvents` applies timed events given as data (set a variable, override
it, release an override) through one mechanism.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # the execution calls the manipulators; only its type is needed here
    from capsule_cosim.harness.master.execution import Execution


@dataclass(frozen=True)
class TimedEvent:
    """Set, override or release one variable at one instant.

    Attributes
    ----------
    time : Fraction
        Instant, s.
    variable : str
        ``component.variable``.
    action : {'set', 'override', 'release'}
        'set': write the variable once (an unconnected input or a tunable parameter,
        e.g. a reference step). 'override': from now on the variable reads ``value``
        for every consumer (a connected input, or an output as seen by its
        consumers and the recorder), or its present value if ``value`` is None
        (freeze, e.g. a camera dropout on ``camera.frame``). 'release': end an override.
    value : float or None
        Value to set or override with.
    """

    time: Fraction
    variable: str
    action: Literal["set", "override", "release"] = "set"
    value: float | None = None


class Manipulator(ABC):
    """Acts on the execution at chosen instants (libcosim's manipulator)."""

    @abstractmethod
    def instants(self) -> Sequence[Fraction]:
        """The instants, s, at which :meth:`apply` must be called."""

    @abstractmethod
    def apply(self, execution: Execution, t: Fraction) -> None:
        """Act at instant ``t`` (s), before the slaves step at that point."""


class ScheduledEvents(Manipulator):
    """Timed events as data (:class:`TimedEvent`), applied in time order.

    Parameters
    ----------
    events : sequence of TimedEvent
        The events; several at one instant apply in the given order.
    """

    def __init__(self, events: Sequence[TimedEvent]) -> None:
        self.events = sorted(events, key=lambda e: e.time)
        self.applied: list[tuple[float, str, str, float | None]] = []

    def instants(self) -> Sequence[Fraction]:
        return sorted({e.time for e in self.events})

    def apply(self, execution: Execution, t: Fraction) -> None:
        for e in self.events:
            if e.time == t:
                value = execution.algorithm.apply_event(e)
                self.applied.append((float(t), e.action, e.variable, value))
