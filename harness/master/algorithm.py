"""The multi-rate algorithm: steps each slave at its own communication step.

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

   **Jacobi** (``exchange="jacobi"``) is the exchange of libcosim and of FMPy's SSP
   simulator, offered so that a run can be compared with theirs: a value crosses a
   link only at the instants common to both ends (multiples of the lcm of the two
   communication steps, from the start), and a slave stepping at ``t`` reads the
   value that crossed last, produced by its source's step ending at or before ``t``,
   whatever the order of the slaves. Every link thus reads its source one
   communication step late.
3. **Sampled blocks keep their own clocks.** A sampled component acts at its exact
   instants ``k / rate`` in ``[t, t + h)`` on the held inputs, so stepping it at its
   own period gives the same samples as stepping it every millisecond.
4. **A controller's computation delay.** The controller samples its inputs at its
   instants ``t_k`` and publishes the command ``delay`` later (``MpcParams.delay_s``,
   configurable; negative means one controller period); the on-off logic publishes one
   period (10 ms) after its sample. The controller's communication step divides its
   period, its delay and the schedule instants (pre-actuation start, control start),
   so a command reaches the drivers at the publication instant; the paper scenarios
   use the gcd of them (50 ms for the MPC with pre-actuation).

With Gauss-Seidel exchange and every step at 1 ms this reproduces the in-process reference loop
(``components.closed_loop.run_closed_loop``) exactly; the scenarios' own steps
(:mod:`capsule_cosim.harness.scenarios.catalogue`: the IMU and estimator at 20 ms, the
MPC at 50 or 100 ms, any component whose instants are not whole milliseconds at 1 ms)
give the same trajectory bit for bit (tests/test_master_execution.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from math import lcm
from typing import Literal

from capsule_cosim.harness.master.manipulators import TimedEvent
from capsule_cosim.harness.master.slaves import Slave, SlaveError
from capsule_cosim.harness.master.timebase import TimeBase

Exchange = Literal["gauss-seidel", "jacobi"]
EXCHANGES: tuple[str, ...] = ("gauss-seidel", "jacobi")
"""Data-exchange orders of :class:`MultiRateAlgorithm`."""


@dataclass(frozen=True)
class Link:
    """A connection compiled to indices: output ``src_out`` of slave ``src`` feeds input
    ``dst_in`` of slave ``dst`` (indices into :attr:`Slave.outputs` / :attr:`Slave.inputs`)."""

    src: int
    src_out: int
    dst: int
    dst_in: int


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
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order (the module's rule 2).
    """

    def __init__(
        self,
        slaves: Sequence[Slave],
        steps: Sequence[Fraction],
        links: Sequence[Link],
        exchange: Exchange = "gauss-seidel",
    ):
        if exchange not in EXCHANGES:
            raise ValueError(f"exchange {exchange!r}: expected one of {', '.join(EXCHANGES)}")
        self.exchange = exchange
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
        self.sent: list[list[float] | None] = [None] * n
        """The inputs last set on each slave: equal ones are not set again (FMI inputs
        keep their values until set)."""
        self.input_overrides: list[dict[int, float]] = [{} for _ in range(n)]
        self.output_overrides: list[dict[int, float]] = [{} for _ in range(n)]
        self.own_values: list[dict[int, float]] = [{} for _ in range(n)]
        self.own_prev_values: list[dict[int, float]] = [{} for _ in range(n)]
        """Per slave, its own values of its overridden outputs, in ``values`` and in
        ``prev_values``: a release in the middle of its step gives a faster consumer the
        slave's own output at the step's start again, which the override had replaced."""
        self.steps_taken = [0] * n
        self.stale = [False] * n
        """Outputs not yet read since the slave's last step: they are read (fmi2Get*)
        when a consumer, an observer or an event first needs them, and not at all when
        nobody does before the slave steps again."""
        self._read = self._reader()
        self.source_slaves = [sorted({a for a, _ in srcs}) for srcs in self.sources]
        # Only a consumer with a shorter step than its source reads the source's
        # previous outputs (rule 1): those must be read before the source steps again.
        self.keeps_previous = [False] * n
        for ln in self.links:
            if self.steps[ln.dst] < self.steps[ln.src]:
                self.keeps_previous[ln.src] = True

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
        self.refresh((i,))  # the outputs before the event, as a consumer would read them
        if e.action == "set":
            if e.value is None:
                raise ValueError(f"event set {e.variable} needs a value")
            s.set_value(var, e.value)
            self.sent[i] = None  # the slave's inputs may no longer be what was sent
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
            if table is self.output_overrides[i]:
                # The recorder and the consumers read the slave's own output from now on:
                # read it again (the overridden one would be held until its next step),
                # and the one its step in progress started from.
                own_prev = self.own_prev_values[i].pop(j, None)
                self.own_values[i].pop(j, None)
                self.stale[i] = True
                self.refresh((i,))
                if own_prev is not None:
                    self.prev_values[i][j] = own_prev
            return None
        value = current if e.value is None else float(e.value)
        if table is self.output_overrides[i]:
            if j not in table:  # the slave's own values, before the first override
                self.own_values[i][j] = self.values[i][j]
                self.own_prev_values[i][j] = self.prev_values[i][j]
            self.values[i][j] = value
            self.prev_values[i][j] = value
        table[j] = value
        return value

    def _input_value(self, i: int, j: int) -> float:
        """The value input ``j`` of slave ``i`` holds now: the one it was last given (in
        its step in progress), else the one its source offers."""
        sent = self.sent[i]
        if sent is not None:
            return sent[j]
        a, b = self.sources[i][j]
        self.refresh((a,))
        return self.input_overrides[i].get(j, self.values[a][b])

    def refresh(self, slaves: Sequence[int]) -> None:
        """Read the outputs of those ``slaves`` whose last step's outputs are unread."""
        stale, read = self.stale, self._read
        for i in slaves:
            if stale[i]:
                read(i)

    def _reader(self) -> Callable[[int], None]:
        """``read(i)``: read slave ``i``'s outputs (with the output overrides in force),
        bound to the algorithm's lists, which keep their identity for its lifetime (a
        read, made at every step of a 1 kHz slave, looks none of them up)."""
        slaves, values, stale, overrides, own = (
            self.slaves,
            self.values,
            self.stale,
            self.output_overrides,
            self.own_values,
        )

        def read(i: int) -> None:
            out = slaves[i].get_outputs()
            oo = overrides[i]
            if oo:
                mine = own[i]
                for j, v in oo.items():
                    mine[j] = out[j]
                    out[j] = v
            values[i] = out
            stale[i] = False

        return read

    def set_start(
        self, tick: int, periods: Sequence[int], tb: TimeBase, stop: int
    ) -> Callable[[int, Sequence[int], float], None]:
        """Initial outputs describe the start tick; ``periods`` are the steps in ticks of
        time base ``tb``, and the run ends at tick ``stop``.

        For Jacobi exchange, every link's held value starts at its source's initial
        output, and crosses again at each multiple of the lcm of its two periods.

        Returns
        -------
        callable
            ``step(tick, due, t)``: step the slaves ``due`` at ``tick`` (time ``t`` s)
            in order, each by its period, the last step shortened to end at ``stop``;
            inputs by the module's rule and exchange order.
        """
        self.t_end = [tick] * len(self.slaves)
        self.start_tick = tick
        self.held = [[self.values[a][b] for a, b in srcs] for srcs in self.sources]
        self.crossing = [
            [lcm(periods[a], periods[i]) for a, _ in srcs] for i, srcs in enumerate(self.sources)
        ]
        return self._stepper(periods, tb, stop)

    def _single_source(self, i: int) -> tuple[int, int, int]:
        """(a, b0, b1) when slave ``i``'s inputs are outputs ``b0 .. b1 - 1`` of slave ``a``
        in order, so that they are one slice of its outputs; else (-1, 0, 0)."""
        srcs = self.sources[i]
        if not srcs:
            return -1, 0, 0
        a, b0 = srcs[0]
        if srcs != [(a, b0 + j) for j in range(len(srcs))]:
            return -1, 0, 0
        return a, b0, b0 + len(srcs)

    def _blame_source(self, i: int, vals: Sequence[float], t: float) -> SlaveError | None:
        """The error of the slave that produced a non-finite value slave ``i`` was given
        at ``t`` (s), when its failure may be that value's; else None (also for a value
        an override wrote). A consumer that refuses the value names only the input: the
        source is what failed."""
        for j, v in enumerate(vals):
            if math.isfinite(v) or j in self.input_overrides[i]:
                continue
            a, b = self.sources[i][j]
            if b in self.output_overrides[a]:
                continue  # an event wrote it: the consumer's refusal is the news
            src, dst = self.slaves[a], self.slaves[i]
            return SlaveError(
                src.name,
                t,
                f"output {src.outputs[b]} = {v!r} is not finite "
                f"(read by {dst.name}.{dst.inputs[j]})",
            )
        return None

    def _stepper(
        self, periods: Sequence[int], tb: TimeBase, stop: int
    ) -> Callable[[int, Sequence[int], float], None]:
        """The step of :meth:`set_start`, its per-run state bound once (a tick costs no
        lookup of it)."""
        # Per slave: (slave, single source or -1, its outputs' slice, keeps previous,
        # step in ticks, step in s).
        plan = [
            (s, *self._single_source(i), self.keeps_previous[i], periods[i], tb.seconds(periods[i]))
            for i, s in enumerate(self.slaves)
        ]
        values, prev, t_end, sent = self.values, self.prev_values, self.t_end, self.sent
        stale, overrides, taken = self.stale, self.input_overrides, self.steps_taken
        output_overrides, own, own_prev = (
            self.output_overrides,
            self.own_values,
            self.own_prev_values,
        )
        sources, source_slaves, held = self.sources, self.source_slaves, self.held
        refresh, read, crossing, start = self.refresh, self._read, self.crossing, self.start_tick
        jacobi = self.exchange == "jacobi"

        def step(tick: int, due: Sequence[int], t: float) -> None:
            if jacobi:
                # Every value crossing a link at this instant crosses before anyone steps.
                since = tick - start
                for i in due:
                    refresh(source_slaves[i])
                    row = held[i]
                    for j, ((a, b), every) in enumerate(zip(sources[i], crossing[i], strict=True)):
                        if since % every == 0:
                            row[j] = values[a][b] if t_end[a] <= tick else prev[a][b]
            for i in due:
                s, a, b0, b1, keeps_previous, h, h_s = plan[i]
                limit = tick + h
                if limit > stop:  # the last step, shortened to end at the stop
                    h_s = tb.seconds(stop - tick)
                    limit = stop
                if jacobi:
                    vals = list(held[i])
                elif a >= 0:
                    # One source, read as one slice of its outputs (a new list).
                    if stale[a]:
                        read(a)
                    vals = (values[a] if t_end[a] <= limit else prev[a])[b0:b1]
                else:
                    for a in source_slaves[i]:
                        if stale[a]:
                            read(a)
                    vals = [
                        values[a][b] if t_end[a] <= limit else prev[a][b] for a, b in sources[i]
                    ]
                ov = overrides[i]
                if ov:
                    for j, v in ov.items():
                        vals[j] = v
                if keeps_previous and stale[i]:
                    read(i)  # they become the previous outputs a consumer may read
                try:
                    if vals != sent[i]:
                        s.set_inputs(vals)
                        sent[i] = vals
                    s.do_step(t, h_s)
                except SlaveError as exc:
                    raise self._blame_source(i, vals, t) or exc from exc
                prev[i] = values[i]
                if output_overrides[i]:
                    own_prev[i] = dict(own[i])
                stale[i] = True
                t_end[i] = limit
                taken[i] += 1

        return step
