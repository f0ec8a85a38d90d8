"""Assemble the master's execution from a loaded scenario, and run it.

The glue between the scenario data (:mod:`capsule_cosim.harness.ssp`), the slaves of
either backend and the master's parts (:mod:`capsule_cosim.harness.master`).
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from capsule_cosim.harness.master import (
    BlockSlave,
    Exchange,
    Execution,
    FmuSlave,
    Link,
    MultiRateAlgorithm,
    ScheduledEvents,
    Slave,
    SlaveError,
    TimeError,
    TimeSeriesObserver,
    UserError,
)
from capsule_cosim.harness.ssp import LoadedScenario

BACKENDS = ("fmu", "inprocess")


def make_slaves(loaded: LoadedScenario, backend: str) -> list[Slave]:
    """One slave per component, in execution order, set up and bound."""
    s = loaded.scenario
    if backend not in BACKENDS:
        raise UserError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    driven = {(c.end_element, c.end_connector) for c in s.connections}
    slaves: list[Slave] = []
    try:
        for c in s.components:
            slave: Slave
            if backend == "fmu":
                if c.name not in loaded.fmus:
                    raise UserError(
                        f"file {loaded.label}: component {c.name}: FMU {c.source} is missing"
                    )
                slave = FmuSlave(c.name, loaded.fmus[c.name])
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
    """
    s = loaded.scenario
    slaves = make_slaves(loaded, backend)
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
    if s.events:
        ex.manipulators.append(ScheduledEvents(s.events))
    return ex, obs


@dataclass
class RunResult:
    """What a run produced.

    Attributes
    ----------
    data : dict of str to ndarray
        Recorded series, ``time`` first (s, SI units).
    wall_s : float
        Wall-clock time of the simulation loop, s.
    sim_s : float
        Simulated time reached, s.
    error : SlaveError or None
        The failure that stopped the run, if any.
    steps : dict of str to int
        Steps taken per component.
    """

    data: dict[str, np.ndarray]
    wall_s: float
    sim_s: float
    error: SlaveError | None = None
    steps: dict[str, int] = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")


def run_loaded(
    loaded: LoadedScenario,
    backend: str = "fmu",
    stop_time: Fraction | None = None,
    progress: Callable[[float], None] | None = None,
    csv_path: Path | None = None,
    exchange: Exchange = "gauss-seidel",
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
        Write the recording there (also after a failure).
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the algorithm.
    """
    stop = loaded.scenario.stop_time if stop_time is None else stop_time
    if stop <= loaded.scenario.start_time:
        raise UserError(f"stop time {float(stop)} s is not after the start time")
    ex, obs = build_execution(loaded, backend, exchange=exchange)
    err: SlaveError | None = None
    t0 = _time.perf_counter()
    try:
        ex.run(stop, progress=progress)
    except SlaveError as exc:
        err = exc
    except TimeError as exc:
        raise UserError(f"file {loaded.label}: {exc}") from None
    finally:
        wall = _time.perf_counter() - t0
        ex.terminate()
    if csv_path is not None:
        obs.write_csv(csv_path)
    steps = {
        sl.name: n for sl, n in zip(ex.algorithm.slaves, ex.algorithm.steps_taken, strict=True)
    }
    return RunResult(obs.arrays(), wall, ex.time, err, steps)
