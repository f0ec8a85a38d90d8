"""One recorded run: load a scenario, run it, write results.csv, metrics.json, trajectory.png.

``results.csv`` is streamed by the master as the run goes, in chunks of at most 0.5 s
of simulated time, so a crash or a kill keeps every row up to the last chunk.
``metrics.json`` holds the closed-loop metrics (gathered chunk by chunk,
:mod:`capsule_cosim.harness.run.accumulate`) with the run's wall-clock figures and its
completion status, and is written whenever the run ends: completed, failed part-way,
stopped by SIGINT or SIGTERM (:mod:`capsule_cosim.harness.run.control`), or by the step
watchdog. Memory does not grow with the length of the run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from capsule_cosim.components.parameters import THETA_REF
from capsule_cosim.harness.master import (
    DEFAULT_STEP_TIMEOUT_S,
    Exchange,
    RowSink,
    SlaveError,
    UserError,
)
from capsule_cosim.harness.master.pacing import RealTimePacer
from capsule_cosim.harness.run.accumulate import MetricsSink, SparseRecord
from capsule_cosim.harness.run.assemble import (
    RunResult,
    check_backend,
    check_stop_time,
    run_loaded,
)
from capsule_cosim.harness.run.control import (
    Interrupted,
    RunControl,
    check_projection,
    pace_guard,
)
from capsule_cosim.harness.run.figures import plot_trajectory
from capsule_cosim.harness.run.overrides import apply_overrides
from capsule_cosim.harness.run.progress import SimTimeBar
from capsule_cosim.harness.scenarios.operating_point import is_reference_step
from capsule_cosim.harness.scenarios.slots import slot_component
from capsule_cosim.harness.ssp import LoadedScenario, load_scenario
from capsule_cosim.harness.workspace import atomic_path, prepare_out, remove_process_folders

DEFAULT_TARGET_RAD = THETA_REF
"""Target when a scenario has no controller (the paper's 30 deg)."""


def controller_settings(loaded: LoadedScenario) -> tuple[float, float]:
    """(target theta_ref in rad, control start in s) from the start values of the
    component in the controller slot (a controller, or the link to one on PC 2)."""
    try:
        ctl = slot_component(loaded.scenario, "controller", loaded.label)
    except UserError:
        return DEFAULT_TARGET_RAD, 0.0
    ref = ctl.parameter("theta_ref")
    start = ctl.parameter("control_start_s")
    return (
        float(ref) if ref is not None else DEFAULT_TARGET_RAD,
        float(start) if start is not None else 0.0,
    )


def judged_target(
    loaded: LoadedScenario, stop: Fraction | float | None = None
) -> tuple[float, float]:
    """What a run's metrics judge: (theta_ref in force at the end, rad; the instant the
    counts start, s).

    The reference is the controller's start value, changed by its reference steps
    (:func:`harness.scenarios.operating_point.is_reference_step`) before ``stop``
    (default: the scenario's stop time). The counts start at control start, or
    at the last change if that is later, so a reference step is judged by the response
    to it.
    """
    ref, t0 = controller_settings(loaded)
    try:
        name = slot_component(loaded.scenario, "controller", loaded.label).name
    except UserError:
        return ref, t0
    end = loaded.scenario.stop_time if stop is None else stop
    changed = None
    for event in sorted(loaded.scenario.events, key=lambda e: e.time):
        if is_reference_step(event, name) and event.time < end and float(event.value) != ref:
            ref, changed = float(event.value), float(event.time)
    return ref, t0 if changed is None else max(t0, changed)


@dataclass(frozen=True)
class RecordedRun:
    """What :func:`record_run` produced.

    Attributes
    ----------
    name : str
        Scenario name.
    result : RunResult
        The master's result (the figure's series, wall time, error, early stop).
    metrics : dict
        The ``metrics.json`` object.
    out : Path
        Output folder.
    """

    name: str
    result: RunResult
    metrics: dict[str, Any]
    out: Path


def record_run(
    path: Path,
    backend: str,
    out: Path | None,
    stop_time: Fraction | None = None,
    plot: bool = True,
    progress: Callable[[float], None] | None = None,
    exchange: Exchange = "gauss-seidel",
    *,
    show_progress: bool = False,
    step_timeout: float | None = DEFAULT_STEP_TIMEOUT_S,
    isolate: bool = False,
    confirmed: bool = False,
    hard_stop: bool = False,
    realtime: float | None = None,
    overrides: Sequence[str] = (),
) -> RecordedRun:
    """Run the scenario at ``path`` and write its three outputs into ``out``.

    Parameters
    ----------
    path : Path
        ``.ssp`` archive or scenario source folder.
    backend : {'fmu', 'inprocess'}
        Slave backend.
    out : Path or None
        Output folder (default ``results/<scenario name>``).
    stop_time : Fraction, optional
        Stop time in s (default: the scenario's).
    plot : bool
        Write ``trajectory.png``.
    progress : callable, optional
        Called with the simulated time, s, now and then.
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the master.
    show_progress : bool
        Draw a progress bar with the time left on stderr.
    step_timeout : float or None
        Wall time one step may take, s (None: no watchdog).
    isolate : bool
        Run each FMU in a child process of its own.
    confirmed : bool
        Run even when the wall time is projected over an hour.
    hard_stop : bool
        When a hung step ignores the watchdog's interrupt, write what ran, print the
        failure and end the process (exit status 1) from the watchdog's thread.
    realtime : float or None
        Pace the run to this many times real time (None: as fast as it goes); the
        overruns and the lateness go into metrics.json.
    overrides : sequence of str
        ``component.variable=value`` parameter values for this run, checked like
        ``.ssv`` values.

    Raises
    ------
    UserError
        Bad input (the scenario, ``out``, a component's set-up) or a run projected over
        an hour without ``confirmed``.
    """
    control = RunControl()
    with control.signals():
        loaded = load_scenario(path, backend=backend)
        try:
            apply_overrides(loaded, list(overrides))
            out = out or Path("results") / loaded.scenario.name
            prepare_out(out)
            with _exclusive(out):
                return _record(
                    loaded,
                    backend,
                    out,
                    stop_time,
                    plot,
                    progress,
                    exchange,
                    control,
                    show_progress=show_progress,
                    step_timeout=step_timeout,
                    isolate=isolate,
                    confirmed=confirmed,
                    hard_stop=hard_stop,
                    pacer=None if realtime is None else RealTimePacer(realtime),
                )
        finally:
            loaded.cleanup()


@contextlib.contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """Hold the output folder for one run: a second run into it is refused.

    Two runs writing one ``results.csv`` would interleave their rows (and a shorter
    run's truncation leaves NUL bytes in the longer one's), each reporting success.
    The lock is the folder's own ``flock``, released by the kernel however the
    process ends, so a killed run leaves no stale lock and no file behind. Where no lock
    can be had (a file system without locks, a folder that cannot be opened for
    reading) the run goes on without one.
    """
    try:
        fd = os.open(out, os.O_RDONLY)
    except OSError:  # a folder this process may write into but not read (mode -wx)
        yield  # no lock to take: the run goes on unheld
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UserError(
                f"--out {out}: another run is writing into this folder; "
                "wait for it to end or use another folder"
            ) from None
        except OSError:
            pass  # a file system without locks (ENOLCK, EOPNOTSUPP: some network mounts)
        yield
    finally:
        os.close(fd)


def _record(
    loaded: LoadedScenario,
    backend: str,
    out: Path,
    stop_time: Fraction | None,
    plot: bool,
    progress: Callable[[float], None] | None,
    exchange: Exchange,
    control: RunControl,
    *,
    show_progress: bool,
    step_timeout: float | None,
    isolate: bool,
    confirmed: bool,
    hard_stop: bool,
    pacer: RealTimePacer | None = None,
) -> RecordedRun:
    s = loaded.scenario
    name = s.name
    stop = s.stop_time if stop_time is None else stop_time
    # What no run could do is refused before its cost is projected.
    check_backend(backend, isolate)
    check_stop_time(loaded, stop)
    check_projection(
        loaded,
        stop,
        "isolate" if isolate else backend,
        confirmed,
        None if pacer is None else pacer.factor,
    )
    if pacer is not None:
        pacer.stopped = lambda: control.stop is not None  # a stop ends the wait at once
    ref, t0 = judged_target(loaded, stop)
    sinks: dict[str, Any] = {}

    def make_sinks(variables: tuple[str, ...]) -> list[RowSink]:
        # Called once the stop time is checked and every component is set up, as
        # results.csv is replaced: the figure and metrics of an earlier run into this
        # folder would sit beside other results (after a kill, say), so until this run
        # writes its own there are none. A refused run leaves the earlier run whole.
        (out / "trajectory.png").unlink(missing_ok=True)
        (out / "metrics.json").unlink(missing_ok=True)
        sinks["metrics"] = MetricsSink(variables, ref, t0)
        sinks["record"] = SparseRecord(variables)
        return [sinks["metrics"], sinks["record"]]

    bar = SimTimeBar(["run"], float(stop)) if show_progress else None
    guard = pace_guard(control, float(s.start_time), float(stop), confirmed)

    def tick(t: float) -> None:
        guard(t)
        if bar is not None:
            bar.update("run", t)
        if progress is not None:
            progress(t)

    started = time.perf_counter()

    def stuck(error: SlaveError) -> None:
        if bar is not None:
            bar.close()
        partial = RunResult({}, time.perf_counter() - started, error.time, error)
        _write_metrics(out, name, backend, exchange, partial, sinks.get("metrics"), None)
        print(f"capsule-cosim run: error: {error} (results written to {out})", file=sys.stderr)
        loaded.cleanup()
        remove_process_folders()  # os._exit skips the exit handlers
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(1)

    try:
        result = run_loaded(
            loaded,
            backend,
            stop_time=stop,
            progress=tick,
            csv_path=out / "results.csv",
            exchange=exchange,
            make_sinks=make_sinks,
            keep=False,
            step_timeout=step_timeout,
            isolate=isolate,
            control=control,
            on_stuck=stuck if hard_stop else None,
            observers=() if pacer is None else (pacer,),
        )
    except SlaveError as exc:  # set-up: a parameter the component refuses, an unloadable FMU
        if control.stop is not None and control.stop.signum is not None:
            # A second signal raised inside an FMU's set-up code, which the FMU reports
            # as its own failure: the run was interrupted, the input is not at fault.
            raise Interrupted(control.stop.signum) from None
        raise UserError(f"file {loaded.label}: {exc}") from None
    finally:
        if bar is not None:
            bar.close()
    record: SparseRecord = sinks["record"]
    data = record.arrays()
    result = dataclasses.replace(result, data=data)
    if result.error is not None and control.stop is not None and control.signal_count > 1:
        # The second signal raised inside an FMU's step, which the FMU reports as its own
        # failure: the run was interrupted, the component is not at fault.
        result = dataclasses.replace(result, error=None, stop=control.stop)
    extra = {}
    if pacer is not None:
        extra = {
            "rt_factor": pacer.factor,
            "rt_overruns": pacer.overruns,
            "rt_lateness_p99_ms": pacer.lateness_p99_ms(),
        }
    metrics = _write_metrics(
        out, name, backend, exchange, result, sinks["metrics"], result.stop, extra
    )
    if plot and data["time"].size:
        plot_trajectory(data, out / "trajectory.png", f"{name} ({backend})", ref)
    return RecordedRun(name, result, metrics, out)


def _write_metrics(
    out: Path,
    name: str,
    backend: str,
    exchange: str,
    result: RunResult,
    sink: MetricsSink | None,
    stopped: Any,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    if sink is not None:
        sink.close()  # fold in the rows still held
    metrics = sink.metrics() if sink is not None and sink.rows else {}
    metrics.update(
        scenario=name,
        backend=backend,
        exchange=exchange,
        wall_time_s=result.wall_s,
        real_time_factor=result.real_time_factor,
        completed=result.error is None and stopped is None,
        error=None if result.error is None else str(result.error),
    )
    metrics.update(extra or {})
    if stopped is not None:
        metrics["stopped"] = f"at t = {result.sim_s:.6f} s: {stopped.message}"
    with atomic_path(out / "metrics.json") as tmp:  # a kill leaves the whole file or none
        tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
