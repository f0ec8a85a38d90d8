"""The paper's eight scenarios run in worker processes, and the report written from them.

:func:`reproduce` builds what is missing or stale (the FMUs and ``.ssp`` archives, for
the FMU backend), runs ``{onoff, mpc_cam30, mpc_cam5, mpc_ekf_cam1} x {0to30, 90to30}``
``jobs`` at a time in worker processes (:func:`run_all`, each worker executing
:func:`capsule_cosim.harness.paper.worker.run_scenario`, simulated time shown on one
tqdm bar) and writes the report (:func:`capsule_cosim.harness.paper.document.write_report`).

A failing claim is a finding, not an error. A simulation that fails is a
:class:`capsule_cosim.harness.master.UserError` raised after the report is written; an
interruption writes the report of the scenarios that finished, then ends the command.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from capsule_cosim.components.parameters import ScheduleParams
from capsule_cosim.harness.master import EXCHANGES, Exchange, TimeError, UserError, to_fraction
from capsule_cosim.harness.paper.document import (
    FIGURES,
    OUTPUT_FILES,
    TITLE,
    Settings,
    write_report,
)
from capsule_cosim.harness.paper.worker import (
    ScenarioRun,
    init_worker,
    run_scenario,
    stop_pool,
    workers_starting,
)
from capsule_cosim.harness.run.assemble import BACKENDS
from capsule_cosim.harness.run.control import MAX_WALL_S, STEP_COST_S, Interrupted
from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG
from capsule_cosim.harness.run.progress import SimTimeBar
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, STOP_TIME, paper_scenario
from capsule_cosim.harness.scenarios.native import NATIVE_SUFFIX
from capsule_cosim.harness.scenarios.resolve import prepare_inputs
from capsule_cosim.harness.workspace import check_earlier_output, log_stderr, prepare_out


@dataclass(frozen=True)
class Reproduction:
    """What :func:`reproduce` wrote and ran.

    Attributes
    ----------
    out : Path
        The output folder.
    metrics : list of dict
        The ``metrics.json`` content, one object per scenario.
    claims : list of dict
        The ``claims.json`` content, one object per claim.
    runs : dict
        Scenario name -> :class:`capsule_cosim.harness.paper.worker.ScenarioRun`
        (metrics and recorded series), in report order.
    """

    out: Path
    metrics: list[dict[str, Any]]
    claims: list[dict[str, Any]]
    runs: dict[str, ScenarioRun]


def default_jobs() -> int:
    """Cores available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_all(
    sources: Mapping[str, Path],
    backend: str,
    stop_time: Fraction | None,
    jobs: int,
    bar: SimTimeBar | None = None,
    exchange: Exchange = "gauss-seidel",
    done: dict[str, ScenarioRun] | None = None,
) -> dict[str, ScenarioRun]:
    """Run the scenarios, ``jobs`` at a time in worker processes (in-process if 1).

    The workers start with SIGINT blocked until their initializer ignores it, so that a
    Ctrl-C while they start reaches the parent alone (an interpreter still starting up
    would print a traceback of its own).

    Parameters
    ----------
    sources : mapping
        Scenario name -> archive or folder, in report order.
    backend : {'fmu', 'inprocess'}
        Slave backend.
    stop_time : Fraction or None
        Stop time, s.
    jobs : int
        Worker processes.
    bar : SimTimeBar or None
        Progress display.
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the master.
    done : dict or None
        Filled with each run as it ends: what an interruption leaves.

    Returns
    -------
    dict
        Scenario name -> :class:`ScenarioRun`, in the order of ``sources``.
    """
    results: dict[str, ScenarioRun] = {} if done is None else done
    if jobs <= 1:
        for name, src in sources.items():
            results[name] = run_scenario(
                name, str(src), backend, stop_time, bar.update if bar else None, exchange
            )
            if bar:
                bar.finish(name)
        return {n: results[n] for n in sources}
    ctx = multiprocessing.get_context("spawn")
    q: Any = ctx.Queue() if bar is not None else None
    stop_reader = threading.Event()

    def reader() -> None:
        """Forward the workers' (name, time) reports to the bar."""
        while not stop_reader.is_set():
            try:
                name, t = q.get(timeout=0.1)
            except queue.Empty:
                continue
            if bar is not None:
                bar.update(name, t)

    thread = threading.Thread(target=reader, daemon=True) if q is not None else None
    if thread is not None:
        thread.start()
    try:
        with ProcessPoolExecutor(
            max_workers=min(jobs, len(sources)),
            mp_context=ctx,
            initializer=init_worker,
            initargs=(q,),
        ) as pool:
            with workers_starting():  # submit starts the workers
                futures: dict[Future[ScenarioRun], str] = {
                    pool.submit(
                        run_scenario, name, str(src), backend, stop_time, None, exchange
                    ): name
                    for name, src in sources.items()
                }
            pending = set(futures)
            try:
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        name = futures[f]
                        try:
                            results[name] = f.result()
                        except BrokenProcessPool:
                            lost = [n for n in sources if n not in results]
                            raise UserError(
                                f"scenario {lost[0]}"
                                + (f" (and {len(lost) - 1} more not finished)" if lost[1:] else "")
                                + ": a worker process ended abruptly (killed, or out of "
                                "memory); no report written, run the command again"
                            ) from None
                        if bar:
                            bar.finish(name)
            except BaseException:
                stop_pool(pool)  # interrupted or failed: the running ones are not waited for
                raise
    finally:
        stop_reader.set()
        if thread is not None:
            thread.join(timeout=2.0)
    return {n: results[n] for n in sources}


def parse_stop_time(text: str | None) -> Fraction | None:
    """``--stop-time`` as an exact fraction; UserError if not a positive time."""
    if text is None:
        return None
    try:
        stop = to_fraction(text)
    except TimeError as exc:
        raise UserError(f"--stop-time {text}: {exc}") from None
    if stop <= 0:
        raise UserError(f"--stop-time {text}: must be positive")
    return stop


def check_stop_time(stop_time: Fraction, backend: str, jobs: int, confirmed: bool) -> None:
    """Refuse a stop time that leaves the claims nothing to compare, or the runs hours.

    The claims compare the controlled parts of the runs, which begin at the controller's
    control start; the projection is each run's component steps times the least cost of
    one (:func:`capsule_cosim.harness.run.control.check_projection`'s bound), shared
    among ``jobs`` workers (at most one per scenario).

    Raises
    ------
    UserError
        ``stop_time`` not after the control start, or projected over
        :data:`~capsule_cosim.harness.run.control.MAX_WALL_S` and not ``confirmed``.
    """
    start = ScheduleParams().control_start_s
    if stop_time <= start:
        raise UserError(
            f"--stop-time {float(stop_time):g}: the claims compare the controlled runs, "
            f"and control starts at {start:g} s"
        )
    steps = sum(
        -(-stop_time // c.step) for n in SCENARIO_NAMES for c in paper_scenario(n).components
    )
    workers = min(jobs, len(SCENARIO_NAMES))
    wall = steps * STEP_COST_S[backend] / workers
    if wall > MAX_WALL_S and not confirmed:
        raise UserError(
            f"--stop-time {float(stop_time):g}: {steps:.3g} component steps in the eight runs, "
            f"at least {wall / 3600:.3g} h of wall time on {workers} worker(s); add --yes to "
            "run it"
        )


def reproduce(
    out: Path,
    backend: str = "fmu",
    jobs: int | None = None,
    stop_time: Fraction | None = None,
    regenerate: bool = False,
    show_progress: bool | None = None,
    log: Callable[[str], None] = log_stderr,
    native: bool = False,
    exchange: Exchange = "gauss-seidel",
    confirmed: bool = False,
) -> Reproduction:
    """Prepare, run the eight scenarios and write the report.

    Parameters
    ----------
    out : Path
        Output folder (created).
    backend : {'fmu', 'inprocess'}
        Slave backend.
    jobs : int or None
        Worker processes (default: the cores).
    stop_time : Fraction or None
        Stop time, s (default: the scenarios').
    regenerate : bool
        Rewrite stale scenario sources from the code.
    show_progress : bool or None
        Draw a progress bar (default: when stderr is a terminal).
    log : callable
        Receives the lines about building (default: stderr).
    native : bool
        Run each paper scenario with native physics (``<name>_native``: the C plant,
        drivers, IMU and camera); the report keeps the paper's names and says so.
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the master (jacobi: as libcosim and FMPy).
    confirmed : bool
        Run even if the eight runs are projected over an hour of wall time.

    Returns
    -------
    Reproduction
        The output folder, the metrics and claims written, and the runs.

    Raises
    ------
    UserError
        Bad options, an output folder that cannot be written or holds files of
        another kind than a report (:func:`~capsule_cosim.harness.workspace.check_earlier_output`),
        or a simulation that failed (after the report is written).
    Interrupted
        SIGINT or SIGTERM during the runs, after the report of those that finished is
        written (its ``detail`` says so).
    """
    if backend not in BACKENDS:
        raise UserError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if exchange not in EXCHANGES:
        raise UserError(f"unknown exchange {exchange!r}; expected one of {', '.join(EXCHANGES)}")
    n_jobs = default_jobs() if jobs is None else jobs
    if n_jobs < 1:
        raise UserError(f"--jobs {jobs}: must be at least 1")
    if stop_time is not None:
        check_stop_time(stop_time, backend, n_jobs, confirmed)
    check_earlier_output(out, (*OUTPUT_FILES, *FIGURES.values()), TITLE)
    prepare_out(out)
    names = [f"{n}{NATIVE_SUFFIX}" for n in SCENARIO_NAMES] if native else None
    inputs = prepare_inputs(backend, names, regenerate=regenerate, log=log)
    # Native variants report under their paper names: the claims are the paper's.
    sources = {n.removesuffix(NATIVE_SUFFIX): p for n, p in inputs.sources.items()}
    stop_f = float(stop_time if stop_time is not None else STOP_TIME)
    progress = sys.stderr.isatty() if show_progress is None else show_progress
    bar = SimTimeBar(list(sources), stop_f) if progress else None
    t0 = time.perf_counter()
    finished: dict[str, ScenarioRun] = {}
    interrupted: KeyboardInterrupt | None = None
    try:
        runs = run_all(sources, backend, stop_time, n_jobs, bar, exchange, finished)
    except KeyboardInterrupt as exc:  # the report of the runs that finished is kept
        interrupted = exc
        runs = {n: finished[n] for n in sources if n in finished}
    finally:
        if bar is not None:
            bar.close()
        inputs.cleanup()
    wall = time.perf_counter() - t0
    signum = int(getattr(interrupted, "signum", signal.SIGINT))
    if interrupted is not None and not runs:
        raise Interrupted(signum, "no scenario had finished, no report written") from None
    first = next(iter(runs.values()))
    failed = [r for r in runs.values() if r.error is not None]
    notes = list(inputs.notes)
    if native:
        notes.append(
            "Native physics: every scenario ran as its <name>_native variant, with the C "
            "FMUs of the plant, drivers, IMU and camera (their sensor noise is the Python "
            "sensors' in distribution, not in its draws)."
        )
    not_run = [n for n in sources if n not in runs]
    if not_run:
        notes.append(
            f"Interrupted: {len(runs)} of {len(sources)} scenarios finished; not run: "
            f"{', '.join(not_run)} (the claims that need them are inconclusive)."
        )
    if failed:
        notes.append(
            "Failed runs (metrics cover the time simulated before the failure): "
            + "; ".join(f"{r.name} at t = {r.sim_s:.3f} s: {r.error}" for r in failed)
        )
    settings = Settings(
        backend=backend,
        exchange=exchange,
        native=native,
        stop_time=float(first.metrics.get("stop_time_s") or stop_f),
        jobs=min(n_jobs, len(sources)),
        wall_s=wall,
        band_deg=float(first.metrics.get("settling_band_deg", SETTLING_BAND_DEG)),
        control_start=first.control_start,
        notes=tuple(notes),
    )
    try:
        metrics, claims = write_report(out, runs, settings)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write the report ({exc})") from None
    if interrupted is not None:
        kept = (
            f"the report of the {len(runs)} of {len(sources)} scenarios that finished "
            f"written to {out} (not run: {', '.join(not_run)})"
            if not_run
            else f"the report of all {len(runs)} scenarios written to {out}"
        )
        raise Interrupted(signum, kept) from None
    if failed:
        r = failed[0]
        raise UserError(
            f"{len(failed)} scenario(s) failed, first {r.name} at t = {r.sim_s:.3f} s: "
            f"{r.error} (report written to {out})"
        )
    return Reproduction(out, metrics, claims, runs)
