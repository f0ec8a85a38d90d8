"""The execution: owns exact time and calls manipulators, then observers, then the algorithm.

Time is integer ticks of a rational base step (:mod:`capsule_cosim.harness.master.timebase`):
the gcd of every communication step, recording period, event time and the span, so
every instant is exact. At each communication point the execution applies the
**manipulators** due (timed events), lets the **observers** record, then has the
**algorithm** step the slaves due at that point. Setting :attr:`Execution.halt` (from
a signal handler, a watchdog or a progress callback) ends the run at the next
communication point, after the observers have recorded it.
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction

from capsule_cosim.harness.master.algorithm import MultiRateAlgorithm
from capsule_cosim.harness.master.manipulators import Manipulator
from capsule_cosim.harness.master.observers import Observer
from capsule_cosim.harness.master.slaves import SlaveError
from capsule_cosim.harness.master.timebase import (
    TimeBase,
    TimeError,
    communication_points,
    format_seconds,
    gcd,
)


@dataclass
class Execution:
    """Owns exact time and runs manipulators, observers and the algorithm.

    Parameters
    ----------
    algorithm : MultiRateAlgorithm
        The algorithm with its slaves.
    start_time : Fraction
        Start time, s.
    manipulators : list of Manipulator
        Timed actions.
    observers : list of Observer
        Recorders.
    """

    algorithm: MultiRateAlgorithm
    start_time: Fraction = Fraction(0)
    manipulators: list[Manipulator] = field(default_factory=list)
    observers: list[Observer] = field(default_factory=list)
    time: float = 0.0
    error: SlaveError | None = None
    halt: str | None = None
    """Why the run should end now (None: run on); checked at every communication point."""

    def timebase(self, stop_time: Fraction) -> TimeBase:
        """The base tick: gcd of every step, recording period, event time and the span."""
        parts = [*self.algorithm.steps, *(o.period for o in self.observers)]
        for m in self.manipulators:
            for t in m.instants():
                if t < self.start_time:
                    raise TimeError(
                        f"event time {format_seconds(t)} s is before the start time "
                        f"{format_seconds(self.start_time)} s"
                    )
            parts += [t - self.start_time for t in m.instants() if self.start_time < t <= stop_time]
        if stop_time > self.start_time:
            parts.append(stop_time - self.start_time)
        if self.start_time:
            parts.append(abs(self.start_time))
        return TimeBase(gcd(parts))

    def run(
        self,
        stop_time: Fraction,
        progress: Callable[[float], None] | None = None,
        progress_every: int = 2000,
    ) -> None:
        """Simulate from the start time to ``stop_time`` s.

        The run returns early, with :attr:`time` the last point recorded, when
        :attr:`halt` is set.

        Raises
        ------
        SlaveError
            When a slave fails; :attr:`error` is set and the observers keep the
            rows recorded so far.
        """
        alg = self.algorithm
        tb = self.timebase(stop_time)
        start = tb.ticks(self.start_time, "start time")
        stop = tb.ticks(stop_time, "stop time")
        n = len(alg.slaves)
        periods = [tb.ticks(s, f"step of {alg.slaves[i].name}") for i, s in enumerate(alg.steps)]
        obs_periods = [tb.ticks(o.period, "recording period") for o in self.observers]
        event_ticks: list[tuple[int, Manipulator, Fraction]] = sorted(
            (
                (tb.ticks(t, "event time"), m, t)
                for m in self.manipulators
                for t in m.instants()
                if t <= stop_time  # events after the stop time never happen
            ),
            key=lambda x: x[0],
        )
        ei = 0
        never = stop + 1
        next_event = event_ticks[0][0] if event_ticks else never
        count = 0
        split: dict[tuple[int, ...], tuple[list[int], list[Observer]]] = {}
        """due -> (slaves due, observers due): a schedule has few distinct due sets."""
        step = alg.set_start(start, periods, tb, stop)
        # The tick's time as TimeBase.seconds computes it, inline (once per tick).
        num, den, observers = tb.base.numerator, tb.base.denominator, self.observers
        # What exists now (modules, slaves, their models) lives for the whole run: kept
        # out of the cyclic collector, a full collection during the loop does not walk
        # it again (one such walk costs about 5 % of a 30 s run with Python FMUs).
        gc.freeze()
        try:
            for tick, due in communication_points([*periods, *obs_periods], start, stop):
                if next_event <= tick:
                    while ei < len(event_ticks) and event_ticks[ei][0] <= tick:
                        _, m, t_exact = event_ticks[ei]
                        if event_ticks[ei][0] >= start:
                            m.apply(self, t_exact)
                        ei += 1
                    next_event = event_ticks[ei][0] if ei < len(event_ticks) else never
                self.time = t = tick * num / den
                parts = split.get(due)
                if parts is None:
                    parts = split[due] = (
                        [i for i in due if i < n],
                        [observers[i - n] for i in due if i >= n],
                    )
                slaves_due, observers_due = parts
                for o in observers_due:
                    o.observe(t, alg, tick)
                if self.halt is not None:
                    return
                if slaves_due:
                    step(tick, slaves_due, t)
                if progress is not None:
                    count += 1
                    if count % progress_every == 0:
                        progress(self.time)
            while ei < len(event_ticks) and event_ticks[ei][0] <= stop:
                _, m, t_exact = event_ticks[ei]
                m.apply(self, t_exact)
                ei += 1
            self.time = tb.seconds(stop)
            for o, p in zip(self.observers, obs_periods, strict=True):
                if (stop - start) % p == 0:
                    o.observe(self.time, alg, stop)
            if progress is not None:
                progress(self.time)
        except SlaveError as exc:
            self.error = exc
            raise
        finally:
            gc.unfreeze()

    def terminate(self) -> None:
        """Terminate every slave (once)."""
        for s in self.algorithm.slaves:
            s.terminate()
