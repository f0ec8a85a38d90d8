"""Assemble the master's execution from a loaded scenario, and run it.

The glue between the scenario data (:mod:`capsule_cosim.harness.ssp`), the slaves of
either backend and the master's parts (:mod:`capsule_cosim.harness.master`). A run
streams its recording to sinks (the CSV file first) as it goes, is timed step by step
by the watchdog, and ends early when its :class:`~capsule_cosim.harness.run.control.RunControl`
asks; whichever way it ends, the slaves are terminated and the sinks closed.
"""

from __future__ import annotations

import contextlib
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from capsule_cosim.harness.master import (
    DEFAULT_STEP_TIMEOUT_S,
    BlockSlave,
    CsvSink,
    Exchange,
    Execution,
    FmuSlave,
    Link,
    MultiRateAlgorithm,
    Observer,
    ProcessSlave,
    RowSink,
    ScheduledEvents,
    Slave,
    SlaveError,
    StepTimeout,
    StepWatchdog,
    TimeError,
    TimeSeriesObserver,
    UserError,
)
from capsule_cosim.harness.master.watchdog import Hang
from capsule_cosim.harness.run.control import RunControl, Stop
from capsule_cosim.harness.scenarios.operating_point import notch_events
from capsule_cosim.harness.ssp import LoadedScenario

BACKENDS = ("fmu", "inprocess")


def check_backend(backend: str, isolate: bool = False) -> None:
    """Refuse an unknown ``backend``, or ``isolate`` with another backend than the FMUs'.

    Raises
    ------
    UserError
        Naming the backend or the option.
    """
    if backend not in BACKENDS:
        raise UserError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    if isolate and backend != "fmu":
        raise UserError("--isolate runs FMUs in child processes; it needs --backend fmu")


def make_slaves(
    loaded: LoadedScenario,
    backend: str,
    isolate: bool = False,
    step_timeout: float | None = DEFAULT_STEP_TIMEOUT_S,
) -> list[Slave]:
    """One slave per component, in execution order, set up and bound.

    ``isolate`` runs each FMU in a child process (:class:`ProcessSlave`, FMU backend
    only), whose calls wait at most ``step_timeout`` s of wall time.
    """
    s = loaded.scenario
    check_backend(backend, isolate)
    driven = {(c.end_element, c.end_connector) for c in s.connections}
    for c in s.components:
        if backend == "fmu" and c.name not in loaded.fmus:
            raise UserError(f"file {loaded.label}: component {c.name}: FMU {c.source} is missing")
    slaves: list[Slave] = []
    try:
        if isolate:  # every child starts at once; each is set up below
            limit = DEFAULT_STEP_TIMEOUT_S if step_timeout is None else step_timeout
            for c in s.components:
                slaves.append(ProcessSlave(c.name, loaded.fmus[c.name], limit))
        for k, c in enumerate(s.components):
            slave: Slave
            if isolate:
                slave = slaves[k]
            elif backend == "fmu":
                slave = FmuSlave(c.name, loaded.fmus[c.name])
                slaves.append(slave)
            else:
                slave = BlockSlave(c.name, c.model)
                slaves.append(slave)
            slave.setup(dict(c.parameters), float(s.start_time))
            inputs = [
                k.name for k in c.connectors if k.kind == "input" and (c.name, k.name) in driven
            ]
            outputs = [k.name for k in c.connectors if k.kind == "output"]
            extra = [
                v.partition(".")[2]
                for v in (*s.recorded, *(e.variable for e in s.events))
                if v.partition(".")[0] == c.name
            ]
            for name in extra:
                if name not in outputs and loaded.variables[c.name][name].causality == "output":
                    outputs.append(name)
            slave.bind(inputs, outputs)
    except BaseException:
        for sl in slaves:
            sl.terminate()
        raise
    return slaves


def build_execution(
    loaded: LoadedScenario,
    backend: str = "fmu",
    record: tuple[str, ...] | None = None,
    record_step: Fraction | None = None,
    exchange: Exchange = "gauss-seidel",
    isolate: bool = False,
    step_timeout: float | None = DEFAULT_STEP_TIMEOUT_S,
) -> tuple[Execution, TimeSeriesObserver]:
    """The execution of a scenario with its recorder.

    Parameters
    ----------
    loaded : LoadedScenario
        Checked scenario.
    backend : {'fmu', 'inprocess'}
        Slave backend.
    record : tuple of str or None
        Variables to record (default: the scenario's list, or every declared output).
    record_step : Fraction or None
        Recording period, s (default: the scenario's).
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the algorithm.
    isolate : bool
        Each FMU in a child process (FMU backend).
    step_timeout : float or None
        Wall-time limit of one call of an isolated FMU, s.
    """
    s = loaded.scenario
    slaves = make_slaves(loaded, backend, isolate, step_timeout)
    index = {sl.name: i for i, sl in enumerate(slaves)}
    links = []
    for c in s.connections:
        a, b = slaves[index[c.start_element]], slaves[index[c.end_element]]
        links.append(
            Link(
                index[c.start_element],
                a.outputs.index(c.start_connector),
                index[c.end_element],
                b.inputs.index(c.end_connector),
            )
        )
    alg = MultiRateAlgorithm(slaves, [c.step for c in s.components], links, exchange)
    names = record or s.recorded or tuple(f"{sl.name}.{o}" for sl in slaves for o in sl.outputs)
    obs = TimeSeriesObserver(names, record_step or s.record_step)
    obs.bind(alg)
    ex = Execution(alg, start_time=s.start_time, observers=[obs])
    events = notch_events(s)  # a reference step moves the estimator's notch with it
    if events:
        ex.manipulators.append(ScheduledEvents(events))
    return ex, obs


@dataclass
class RunResult:
    """What a run produced.

    Attributes
    ----------
    data : dict of str to ndarray
        Recorded series, ``time`` first (s, SI units); empty series when the rows were
        only streamed to sinks.
    wall_s : float
        Wall-clock time of the simulation loop, s.
    sim_s : float
        Simulated time reached, s.
    error : SlaveError or None
        The failure that stopped the run, if any (a hung step included).
    steps : dict of str to int
        Steps taken per component.
    stop : Stop or None
        Why the run ended early at :attr:`sim_s` without a failure (a signal, the
        wall-time projection).
    rows : int
        Rows recorded.
    start_s : float
        Start time of the run, s (the SSD's ``startTime``).
    """

    data: dict[str, np.ndarray]
    wall_s: float
    sim_s: float
    error: SlaveError | None = None
    steps: dict[str, int] = field(default_factory=dict)
    stop: Stop | None = None
    rows: int = 0
    start_s: float = 0.0

    @property
    def simulated_s(self) -> float:
        """Simulated time span of the run, s (from its start to :attr:`sim_s`)."""
        return self.sim_s - self.start_s

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("inf")


def check_stop_time(loaded: LoadedScenario, stop: Fraction) -> None:
    """Refuse a stop time ``stop`` (s) the run of ``loaded`` cannot end on.

    Raises
    ------
    UserError
        ``stop`` is not after the start time, or not a whole number of base steps after it.
    """
    if stop <= loaded.scenario.start_time:
        raise UserError(f"stop time {float(stop)} s is not after the start time")
    base = loaded.scenario.base_step
    if ((stop - loaded.scenario.start_time) / base).denominator != 1:
        raise UserError(
            f"stop time {float(stop)} s is not a whole number of base steps of "
            f"{float(base)} s after the start"
        )


def run_loaded(
    loaded: LoadedScenario,
    backend: str = "fmu",
    stop_time: Fraction | None = None,
    progress: Callable[[float], None] | None = None,
    csv_path: Path | None = None,
    exchange: Exchange = "gauss-seidel",
    *,
    make_sinks: Callable[[tuple[str, ...]], Sequence[RowSink]] | None = None,
    keep: bool = True,
    step_timeout: float | None = DEFAULT_STEP_TIMEOUT_S,
    isolate: bool = False,
    control: RunControl | None = None,
    on_stuck: Callable[[SlaveError], None] | None = None,
    observers: Sequence[Observer] = (),
) -> RunResult:
    """Run a loaded scenario; on a slave failure the rows so far are kept (and written).

    Parameters
    ----------
    loaded : LoadedScenario
        Checked scenario.
    backend : {'fmu', 'inprocess'}
        Slave backend.
    stop_time : Fraction or None
        Stop time, s (default: the scenario's DefaultExperiment).
    progress : callable or None
        Called with the simulated time, s, now and then.
    csv_path : Path or None
        Stream the recording there, chunk by chunk.
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the algorithm.
    make_sinks : callable or None
        Given the recorded variables, returns further receivers of the recorded rows
        (after the CSV file).
    keep : bool
        Keep the whole record in memory for :attr:`RunResult.data`.
    step_timeout : float or None
        Wall-time limit of one step, s (None: no watchdog).
    isolate : bool
        Each FMU in a child process (FMU backend).
    control : RunControl or None
        Ends the run early when asked.
    on_stuck : callable or None
        Called from the watchdog's thread with the failure when a hung step does not
        return even after the interrupt; the recording is flushed and the slaves'
        files removed first. It should end the process.
    observers : sequence of Observer
        Further observers of the execution (e.g. real-time pacing).

    Raises
    ------
    SlaveError
        A slave failed during set-up.
    UserError
        The stop time is not after the start or not on a base step, or an instant is not
        representable.
    """
    stop = loaded.scenario.stop_time if stop_time is None else stop_time
    check_stop_time(loaded, stop)
    ex, obs = build_execution(
        loaded, backend, exchange=exchange, isolate=isolate, step_timeout=step_timeout
    )
    ex.observers.extend(observers)
    slaves = ex.algorithm.slaves
    err: SlaveError | None = None
    watchdog: StepWatchdog | None = None
    wall = 0.0
    try:
        if csv_path is not None:
            obs.sinks.append(CsvSink(csv_path, obs.variables))
        if make_sinks is not None:
            obs.sinks.extend(make_sinks(obs.variables))
        obs.keep = keep
        if control is not None:
            control.attach(ex)
        if step_timeout is not None:

            def on_hang(hang: Hang) -> None:
                if control is not None:
                    control.request(Stop("timeout", hang.message()))

            def stuck(hang: Hang) -> None:
                with contextlib.suppress(Exception):
                    obs.close()
                for sl in slaves:
                    with contextlib.suppress(Exception):
                        sl.discard()
                if on_stuck is not None:
                    on_stuck(hang.error())

            watchdog = StepWatchdog(slaves, step_timeout, lambda: ex.time, on_hang, stuck)
        t0 = _time.perf_counter()
        try:
            with watchdog if watchdog is not None else contextlib.nullcontext():
                ex.run(stop, progress=progress)
        except SlaveError as exc:
            err = exc
        except StepTimeout:
            pass  # the watchdog's hang, reported below
        except TimeError as exc:
            raise UserError(f"file {loaded.label}: {exc}") from None
        finally:
            wall = _time.perf_counter() - t0
        if watchdog is not None and watchdog.hang is not None:
            err = watchdog.hang.error()
    finally:
        ex.terminate()
        obs.close()
    steps = {sl.name: n for sl, n in zip(slaves, ex.algorithm.steps_taken, strict=True)}
    data = obs.arrays() if keep else {"time": np.empty(0)}
    early = ex.halt is not None and ex.time < float(stop)  # a request after the end is moot
    halted = control.stop if control is not None and early and err is None else None
    return RunResult(
        data, wall, ex.time, err, steps, halted, obs.rows_seen, float(loaded.scenario.start_time)
    )
