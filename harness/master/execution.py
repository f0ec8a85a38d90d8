"""The master algorithm, in libcosim's parts: execution, algorithm, manipulators, observers.

* :class:`Execution` owns exact time (integer ticks of a rational base step, see
  :mod:`capsule_cosim.harness.master.timebase`) and, at each communication point, calls the
  **manipulators** (timed events), then the **observers** (recording), then the
  **algorithm** (stepping the slaves due at that point).
* :class:`MultiRateAlgorithm` steps each slave at its own communication step and
  exchanges data by the rule below.
* :class:`ScheduledEvents` applies timed events given as data (set a variable,
  override it, release an override) through one mechanism.
* :class:`TimeSeriesObserver` records chosen output variables at a chosen period
  to memory and writes CSV with the time column first.

Data-exchange rule
------------------
A slave's outputs after ``do_step(t, h)`` describe ``t + h`` (FMI 2.0); the master
remembers, per slave, those outputs and the ones before them.

1. **Zero-order hold of the latest completed output, never from beyond the
   consumer's step.** A slave about to step over ``[t, t + h)`` gets, on each
   connected input, its source's most recent output that describes a time
   ``<= t + h``, held over the whole step. A source with a longer step than its
   consumer (a controller stepped at 25 ms feeding 1 ms drivers) is therefore read
   at the end of its own step, not a step early; a sampled source stepped at its own
   period is read as soon as it has sampled.
2. **Gauss-Seidel along the signal chain at a shared point.** Slaves due at the same
   communication point step in the execution order, the order of the components in
   the SSD: sensors, estimator, controller, drivers, plant. A slave later in the
   order sees what its sources produced at this very point (by rule 1, when their
   step is not longer than its own): the estimator at ``t`` uses the IMU sample of
   ``t``, the plant uses the drivers' currents of the same step. Feedback edges
   (plant -> sensors, drivers -> controller) read the source's previous step, which
   for the plant is the state at ``t``. This removes the needless one-step delay per
   link of a Jacobi scheme.
3. **Sampled blocks keep their own clocks.** A sampled component acts at its exact
   instants ``k / rate`` in ``[t, t + h)`` on the held inputs, so stepping it at its
   own period gives the same samples as stepping it every millisecond.
4. **A controller's computation delay.** The controller samples its inputs at its
   instants ``t_k`` and publishes the command ``delay`` later (``MpcParams.delay_s``,
   configurable; negative means one controller period); the on-off logic publishes at
   the end of its communication step (one 10 ms period). The controller's
   communication step divides its period, its delay and the schedule instants
   (pre-actuation start, control start), so a command reaches the drivers at the
   publication instant; the paper scenarios use the gcd of them (25 ms for the MPC
   with pre-actuation).

With every step at 1 ms this reproduces the in-process reference loop
(``components.closed_loop.run_closed_loop``) exactly; the paper scenarios with the
IMU and estimator at 20 ms and the MPC at 25 or 125 ms give the same trajectory
bit for bit (tests/test_master_execution.py).
"""

from __future__ import annotations

import csv
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Literal

import numpy as np
from capsule_cosim.harness.master.slaves import Slave, SlaveError
from capsule_cosim.harness.master.timebase import TimeBase, communication_points, gcd


@dataclass(frozen=True)
class Link:
    """A connection compiled to indices: output ``src_out`` of slave ``src`` feeds input
    ``dst_in`` of slave ``dst`` (indices into :attr:`Slave.outputs` / :attr:`Slave.inputs`)."""

    src: int
    src_out: int
    dst: int
    dst_in: int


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


class Observer(ABC):
    """Sees the system at chosen communication points (libcosim's observer)."""

    period: Fraction

    @abstractmethod
    def observe(self, t: float, algorithm: MultiRateAlgorithm, tick: int = 0) -> None:
        """Record the system at time ``t`` s (= ``tick``): each slave's latest outputs."""


class TimeSeriesObserver(Observer):
    """Records output variables at a fixed period, to memory and CSV.

    Parameters
    ----------
    variables : sequence of str
        ``component.output`` names.
    period : Fraction
        Recording period, s.
    """

    def __init__(self, variables: Sequence[str], period: Fraction) -> None:
        self.variables = tuple(variables)
        self.period = Fraction(period)
        self.time: list[float] = []
        self.rows: list[list[float]] = []
        self._index: list[tuple[int, int]] = []

    def bind(self, algorithm: MultiRateAlgorithm) -> None:
        """Resolve the variable names to (slave, output) indices."""
        self._index = [algorithm.output_index(v) for v in self.variables]

    def observe(self, t: float, algorithm: MultiRateAlgorithm, tick: int = 0) -> None:
        values = algorithm.values
        self.time.append(t)
        self.rows.append([values[s][o] for s, o in self._index])

    def arrays(self) -> dict[str, np.ndarray]:
        """``{'time': ..., 'component.variable': ...}`` as float arrays (s, SI units)."""
        data = np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.variables))
        out = {"time": np.array(self.time, dtype=float)}
        for j, name in enumerate(self.variables):
            out[name] = data[:, j]
        return out

    def write_csv(self, path: Path) -> None:
        """CSV with a header row, ``time`` first (readable by ``fmpy.util.read_csv``)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time", *self.variables])
            for t, row in zip(self.time, self.rows, strict=True):
                w.writerow([repr(t), *(repr(v) for v in row)])


class MultiRateAlgorithm:
    """Steps each slave at its own communication step; the data-exchange rule of the module.

    Parameters
    ----------
    slaves : sequence of Slave
        Set-up and bound slaves, in execution order.
    steps : sequence of Fraction
        Communication step of each slave, s.
    links : sequence of Link
        The connections.
    """

    def __init__(self, slaves: Sequence[Slave], steps: Sequence[Fraction], links: Sequence[Link]):
        self.slaves = list(slaves)
        self.steps = [Fraction(s) for s in steps]
        self.links = list(links)
        self.names = {s.name: i for i, s in enumerate(self.slaves)}
        n = len(self.slaves)
        self.sources: list[list[tuple[int, int]]] = [
            [(-1, -1)] * len(s.inputs) for s in self.slaves
        ]
        for ln in self.links:
            self.sources[ln.dst][ln.dst_in] = (ln.src, ln.src_out)
        for i, s in enumerate(self.slaves):
            missing = [s.inputs[j] for j, src in enumerate(self.sources[i]) if src[0] < 0]
            if missing:
                raise ValueError(f"{s.name}: bound inputs without a source: {missing}")
        self.values: list[list[float]] = [s.get_outputs() for s in self.slaves]
        self.prev_values: list[list[float]] = [list(v) for v in self.values]
        self.t_end: list[int] = [-(2**62)] * n
        """Tick that each slave's current outputs describe (its last step's end)."""
        self.input_overrides: list[dict[int, float]] = [{} for _ in range(n)]
        self.output_overrides: list[dict[int, float]] = [{} for _ in range(n)]
        self.steps_taken = [0] * n

    def output_index(self, variable: str) -> tuple[int, int]:
        """(slave, output) indices of ``component.output``."""
        comp, _, var = variable.partition(".")
        if comp not in self.names:
            raise KeyError(f"no component {comp!r} (in {variable!r})")
        i = self.names[comp]
        if var not in self.slaves[i].outputs:
            raise KeyError(f"{variable!r} is not a bound output of {comp}")
        return i, self.slaves[i].outputs.index(var)

    def apply_event(self, e: TimedEvent) -> float | None:
        """Apply one event now; returns the value applied."""
        comp, _, var = e.variable.partition(".")
        i = self.names[comp]
        s = self.slaves[i]
        if e.action == "set":
            if e.value is None:
                raise ValueError(f"event set {e.variable} needs a value")
            s.set_value(var, e.value)
            return e.value
        if var in s.inputs:
            j = s.inputs.index(var)
            table = self.input_overrides[i]
            current = self._input_value(i, j)
        else:
            j = s.outputs.index(var)
            table = self.output_overrides[i]
            current = self.values[i][j]
        if e.action == "release":
            table.pop(j, None)
            return None
        value = current if e.value is None else float(e.value)
        table[j] = value
        if table is self.output_overrides[i]:
            self.values[i][j] = value
            self.prev_values[i][j] = value
        return value

    def _input_value(self, i: int, j: int) -> float:
        a, b = self.sources[i][j]
        return self.input_overrides[i].get(j, self.values[a][b])

    def set_start(self, tick: int) -> None:
        """Initial outputs describe the start tick."""
        self.t_end = [tick] * len(self.slaves)

    def visible(self, tick: int, limit: int) -> list[list[float]]:
        """Each slave's output list describing the latest time <= ``limit`` ticks.

        A slave's current outputs describe the end of its last step (``t_end``); its
        previous outputs describe the start of that step, which is never after the
        present ``tick``.
        """
        t_end = self.t_end
        return [
            cur if te <= limit else prev
            for cur, prev, te in zip(self.values, self.prev_values, t_end, strict=True)
        ]

    def step(
        self, tb: TimeBase, tick: int, due: Sequence[int], periods: Sequence[int], stop: int
    ) -> None:
        """Step the slaves ``due`` at ``tick`` in order (Gauss-Seidel), each by its period
        (the last step shortened to end at ``stop``); inputs by the module's rule."""
        t = tb.seconds(tick)
        values, prev, t_end = self.values, self.prev_values, self.t_end
        for i in due:
            s = self.slaves[i]
            h = min(periods[i], stop - tick)
            limit = tick + h
            vals = [values[a][b] if t_end[a] <= limit else prev[a][b] for a, b in self.sources[i]]
            ov = self.input_overrides[i]
            if ov:
                for j, v in ov.items():
                    vals[j] = v
            s.set_inputs(vals)
            s.do_step(t, tb.seconds(h))
            out = s.get_outputs()
            oo = self.output_overrides[i]
            if oo:
                for j, v in oo.items():
                    out[j] = v
            prev[i] = values[i]
            values[i] = out
            t_end[i] = limit
            self.steps_taken[i] += 1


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

    def timebase(self, stop_time: Fraction) -> TimeBase:
        """The base tick: gcd of every step, recording period, event time and the span."""
        parts = [*self.algorithm.steps, *(o.period for o in self.observers)]
        for m in self.manipulators:
            parts += [t - self.start_time for t in m.instants() if t != self.start_time]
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
            ((tb.ticks(t, "event time"), m, t) for m in self.manipulators for t in m.instants()),
            key=lambda x: x[0],
        )
        ei = 0
        count = 0
        alg.set_start(start)
        try:
            for tick, due in communication_points([*periods, *obs_periods], start, stop):
                while ei < len(event_ticks) and event_ticks[ei][0] <= tick:
                    _, m, t_exact = event_ticks[ei]
                    if event_ticks[ei][0] >= start:
                        m.apply(self, t_exact)
                    ei += 1
                self.time = tb.seconds(tick)
                slaves_due = [i for i in due if i < n]
                for i in due:
                    if i >= n:
                        self.observers[i - n].observe(self.time, alg, tick)
                if slaves_due:
                    alg.step(tb, tick, slaves_due, periods, stop)
                count += 1
                if progress is not None and count % progress_every == 0:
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

    def terminate(self) -> None:
        """Terminate every slave (once)."""
        for s in self.algorithm.slaves:
            s.terminate()


def real_time_factor(sim_seconds: float, wall_seconds: float) -> float:
    """Simulated time per wall-clock time (> 1: faster than real time)."""
    return sim_seconds / wall_seconds if wall_seconds > 0 else math.inf
