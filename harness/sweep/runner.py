"""Run a sweep on Dask distributed: a local cluster of processes, or a cluster by address.

Each cell is one task (:func:`capsule_cosim.harness.sweep.worker.run_cell`). By default
the tasks run on a :class:`distributed.LocalCluster` of worker *processes* with one
thread each: the pythonfmu FMUs of a run share their process's interpreter (its
``sys.modules`` and its GIL), so two runs must never share a process. With a scheduler
address the tasks run on that cluster. The base scenarios travel to the workers as
bytes (scattered once to every worker) and are extracted in each worker's own folder,
so a worker needs the package installed but not this machine's files.

The cluster options (:func:`check_cluster`), the cells' values
(:func:`capsule_cosim.harness.sweep.cells.expand`) and each cell's stop time
(:func:`check_stop_times`) are checked first, before the cluster starts and before the
output folder is touched. Results are gathered as they
complete and written at once (:class:`capsule_cosim.harness.sweep.table.ResultStore`);
cells already in the output folder are skipped, a failed cell is recorded with its
error and the sweep goes on.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import dask
from distributed import Client, LocalCluster, as_completed
from tqdm import tqdm

from capsule_cosim.harness.master import UserError, format_seconds
from capsule_cosim.harness.run.control import MAX_WALL_S, STEP_COST_S
from capsule_cosim.harness.sweep.cells import (
    Base,
    Cell,
    Timing,
    columns,
    expand,
    prepare_bases,
)
from capsule_cosim.harness.sweep.spec import SweepSpec
from capsule_cosim.harness.sweep.table import ResultStore
from capsule_cosim.harness.sweep.worker import (
    HANG_TOPIC,
    CellSettings,
    generated_variant,
    overridden,
    run_cell,
)
from capsule_cosim.harness.workspace import log_stderr, prepare_out

CONNECT_TIMEOUT_S = 20.0
"""Longest wait for a running scheduler to answer, s."""
WORKER_TIMEOUT_S = 60.0
"""How long to wait for a worker to join a cluster given by address, s."""
LOCAL_WORKER_CONFIG = {"distributed.worker.profile.enabled": False}
"""Dask settings of the local cluster's workers: no statistical profiler (it samples the
running task's stack every 10 ms, taking the GIL from a pure-Python simulation)."""


@dataclass(frozen=True)
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    out : Path
        Output folder.
    cells : int
        Cells of the spec.
    skipped : int
        Cells already in the folder, not run again.
    ran : int
        Cells run now.
    failed : int
        Cells of the table whose run failed.
    wall_s : float
        Wall-clock time of the whole sweep, s.
    prepare_s : float
        Of which preparing it, s: resolving and loading the scenarios, expanding the
        cells, reading the output folder.
    run_s : float
        Of which running the cells, s: from the cluster's start (none with a given
        client) to the last result written.
    workers : int
        Workers of the cluster (0 if nothing ran).
    dashboard : str or None
        Address of the Dask dashboard.
    """

    out: Path
    cells: int
    skipped: int
    ran: int
    failed: int
    wall_s: float
    prepare_s: float
    run_s: float
    workers: int
    dashboard: str | None


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def check_cluster(scheduler: str | None = None, workers: int | None = None) -> None:
    """Refuse cluster options that cannot work (before anything starts or is written).

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (None: a local cluster).
    workers : int, optional
        Worker processes of the local cluster.

    Raises
    ------
    UserError
        ``workers`` below 1, or given with ``scheduler``.
    """
    if scheduler is not None and workers is not None:
        raise UserError("--workers applies to the local cluster; omit it with --scheduler")
    if workers is not None and workers < 1:
        raise UserError(f"--workers {workers}: must be at least 1")


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.3g} h" if seconds >= 3600 else f"{seconds:.0f} s"


def _check_timing(
    spec: SweepSpec, cell: Cell, timing: Timing, varied: bool, confirmed: bool
) -> None:
    """Refuse the stop time for one cell's timing, as ``capsule-cosim run`` would."""
    stop = timing.stop_time if spec.stop_time is None else spec.stop_time
    what = "stop time (the scenario's)" if spec.stop_time is None else "stop_time"
    where = f"file {spec.path}: {what} {float(stop):g} s"
    cell_of = f"scenario {cell.scenario}"
    if varied:
        # the generated variant's steps follow its values: name them
        cell_of += " with " + ", ".join(f"{t} = {v!r}" for t, v in cell.values)
    span = stop - timing.start_time
    if span <= 0:
        raise UserError(
            f"{where} is not after the start time {format_seconds(timing.start_time)} s "
            f"of {cell_of}"
        )
    if (span / timing.base_step).denominator != 1:
        raise UserError(
            f"{where} is not a whole number of base steps of {float(timing.base_step):g} s "
            f"after the start of {cell_of}"
        )
    steps = sum(-(-span // step) for step in timing.steps)
    wall = steps * STEP_COST_S.get(spec.backend, min(STEP_COST_S.values()))
    if wall > MAX_WALL_S and not confirmed:
        raise UserError(
            f"{where} means {steps:.3g} component steps in a cell of {cell_of}, at least "
            f"{_hours(wall)} of wall time for that cell alone; add --yes to run it"
        )


def check_stop_times(
    spec: SweepSpec,
    bases: Mapping[str, Base],
    cells: Sequence[Cell],
    confirmed: bool = False,
) -> None:
    """Refuse a stop time that a cell's run would refuse, before any cell runs.

    Each cell's scenario is checked as ``capsule-cosim run`` checks its own: the stop
    time after the start, a whole number of base steps after it, and the run's least
    wall time (its component steps times the least cost of one) within
    :data:`~capsule_cosim.harness.run.control.MAX_WALL_S` unless ``confirmed``. A
    variant's steps follow its rates (generated or overridden alike), so its scenario
    is made here; one whose configuration refuses its values is left to fail in its own
    run, where the sweep records the error as it records any failed cell.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    bases : mapping
        Its base scenarios (:func:`capsule_cosim.harness.sweep.cells.prepare_bases`).
    cells : sequence of Cell
        Its cells (:func:`capsule_cosim.harness.sweep.cells.expand`).
    confirmed : bool
        Accept cells projected over the wall-time limit.

    Raises
    ------
    UserError
        Naming the spec, the stop time, and the cell's scenario (and, for a generated
        variant whose steps differ from its base's, the cell's values).
    """
    seeds = set() if spec.seeds is None else set(spec.seeds.targets)
    checked: set[tuple[str, Timing]] = set()
    variants: dict[tuple[str, tuple[tuple[str, Any], ...]], Timing | None] = {}
    for cell in cells:
        base = bases[cell.scenario]
        # The seeds axis sets noise seeds, which do not enter the communication steps:
        # cells that differ only by their seeds share one timing.
        memo = (cell.scenario, tuple((t, v) for t, v in cell.values if t not in seeds))
        if memo not in variants:
            try:
                if cell.mode == "generate":
                    variant = generated_variant(cell.scenario, cell.values)
                else:
                    variant = overridden(base.scenario, cell.values)
                variants[memo] = Timing.of(variant)
            except (ValueError, UserError):
                variants[memo] = None
        timing = variants[memo]
        if timing is None or (cell.scenario, timing) in checked:
            continue
        checked.add((cell.scenario, timing))
        _check_timing(spec, cell, timing, timing != base.timing, confirmed)


@contextlib.contextmanager
def dask_client(
    scheduler: str | None = None,
    workers: int | None = None,
    dashboard_address: str = ":8787",
) -> Iterator[Any]:
    """A Dask client: of a new local cluster of processes, or of the cluster at ``scheduler``.

    Parameters
    ----------
    scheduler : str, optional
        ``tcp://host:8786`` of a running scheduler (None: start a local cluster).
    workers : int, optional
        Worker processes of the local cluster, one thread each (default: the cores).
    dashboard_address : str
        Where the local cluster serves its dashboard (``:0``: any free port).

    Raises
    ------
    UserError
        ``workers`` below 1 or given with ``scheduler``; a scheduler that cannot be
        reached or has no worker within :data:`WORKER_TIMEOUT_S`.
    """
    check_cluster(scheduler, workers)
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S:g}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise UserError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        try:
            try:
                client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            except TimeoutError:
                raise UserError(
                    f"--scheduler {scheduler}: no worker joined within {WORKER_TIMEOUT_S:g} s"
                ) from None
            yield client
        finally:
            client.close()
        return
    n = available_cores() if workers is None else workers
    with (
        dask.config.set(LOCAL_WORKER_CONFIG),
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=dashboard_address,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def dashboard_line(client: Any) -> str:
    """The line that names the dashboard's address (and what it needs, if missing)."""
    link = client.dashboard_link
    if importlib.util.find_spec("bokeh") is None:
        return f"Dask dashboard: {link} (install bokeh>=3.1 to see its pages)"
    return f"Dask dashboard: {link}"


def stuck_steps(client: Any) -> dict[str, str]:
    """Task key -> the hang that ended its worker, as the workers published them."""
    return {
        str(msg["task"]): str(msg["error"])
        for _, msg in client.get_events(HANG_TOPIC)
        if isinstance(msg, dict) and "task" in msg and "error" in msg
    }


def failed_row(cell: Cell, exc: BaseException, hang: str | None = None) -> dict[str, Any]:
    """The row of a cell whose task did not return (a worker lost, a task cancelled).

    ``hang`` is the stuck step that ended a worker running it, if one was published
    (:func:`~capsule_cosim.harness.sweep.worker.end_worker`): the row names it.
    """
    error = f"{type(exc).__name__}: {exc}"
    if hang is not None:
        error = f"{hang}; the worker running it was ended ({type(exc).__name__})"
    return {**cell.identification(), "status": "failed", "error": error}


def _settings(spec: SweepSpec) -> dict[str, Any]:
    return {
        "stop_time_s": None if spec.stop_time is None else str(spec.stop_time),
        "backend": spec.backend,
        "exchange": spec.exchange,
        "variant": spec.variant,
        "metrics": list(spec.metrics),
    }


def run_sweep(
    spec: SweepSpec,
    out: Path,
    scheduler: str | None = None,
    workers: int | None = None,
    client: Any = None,
    progress: bool = False,
    retry_failed: bool = False,
    dashboard_address: str = ":8787",
    log: Callable[[str], None] = log_stderr,
    confirmed: bool = False,
) -> SweepOutcome:
    """Run the cells of ``spec`` not yet in ``out`` and write the results table there.

    Every check comes first (:func:`check_cluster`, the cells' values, their stop time
    by :func:`check_stop_times`, and a running scheduler's reach); only then is ``out``
    made and written and a local cluster started (only if a cell is left to run).

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    out : Path
        Output folder (see :mod:`capsule_cosim.harness.sweep.table`).
    scheduler : str, optional
        Address of a running Dask scheduler (None: a local cluster).
    workers : int, optional
        Worker processes of the local cluster (default: the cores).
    client : distributed.Client, optional
        Use this client (``scheduler`` and ``workers`` are then ignored).
    progress : bool
        Show a progress bar over the cells (tqdm, on stderr).
    retry_failed : bool
        Run the cells recorded as failed again.
    dashboard_address : str
        Dashboard address of the local cluster.
    log : callable
        Receives the lines to show (the counts, the dashboard's address).
    confirmed : bool
        Run cells whose wall time is projected over an hour (``--yes``).

    Raises
    ------
    UserError
        Bad cluster options, a bad spec entry, a scenario that does not load, a value or
        stop time a cell cannot take, an output folder that cannot be written or holds
        a sweep with other settings.
    """
    t0 = time.perf_counter()
    if client is None:
        check_cluster(scheduler, workers)
    bases = prepare_bases(spec, log)
    cells = expand(spec, bases)
    check_stop_times(spec, bases, cells, confirmed)
    with contextlib.ExitStack() as clients:
        if client is None and scheduler is not None:
            # A scheduler out of reach refuses the sweep before its folder is written.
            client = clients.enter_context(dask_client(scheduler, None, dashboard_address))
        store = ResultStore(out, columns(spec, bases), _settings(spec))
        prepare_out(Path(out))
        digests = {name: b.payload.digest for name, b in bases.items()}
        done = store.open(digests)
        changed = [
            n for n, d in store.previous.get("scenarios", {}).items() if digests.get(n, d) != d
        ]
        if changed and done:
            log(
                f"note: {', '.join(changed)} changed since earlier cells in {out} ran (other "
                "FMU or scenario bytes); those cells are kept and new cells run with the "
                "present bytes: use another --out to run them all again"
            )
        todo = [
            c
            for c in cells
            if c.key not in done or (retry_failed and done[c.key].get("status") != "ok")
        ]
        log(
            f"sweep {spec.path.name}: {len(cells)} cells, {len(cells) - len(todo)} already in "
            f"{out}, {len(todo)} to run"
        )
        order = [c.key for c in cells]
        n_workers, dashboard = 0, None
        t_prepared = time.perf_counter()
        try:
            if todo:
                settings = CellSettings(spec.stop_time, spec.backend, spec.exchange, spec.metrics)
                if client is None:
                    client = clients.enter_context(dask_client(None, workers, dashboard_address))
                dashboard = str(client.dashboard_link)
                n_workers = len(client.scheduler_info(n_workers=-1).get("workers", {}))
                log(f"{dashboard_line(client)}; {n_workers} worker(s)")
                _gather(client, todo, settings, bases, store, progress)
        finally:
            table = store.finish(order)
    t_end = time.perf_counter()
    statuses = table.column("status").to_pylist()
    return SweepOutcome(
        out=Path(out),
        cells=len(cells),
        skipped=len(cells) - len(todo),
        ran=len(todo),
        failed=sum(s != "ok" for s in statuses),
        wall_s=t_end - t0,
        prepare_s=t_prepared - t0,
        run_s=t_end - t_prepared,
        workers=n_workers,
        dashboard=dashboard,
    )


SCATTER_TRIES = 3
"""Attempts at giving the workers a scenario: a worker lost meanwhile fails one (its
nanny starts another, or the cluster goes on with the others)."""


def _broadcast(client: Any, name: str, payload: Any) -> Any:
    """``payload`` on every worker, as one future (UserError when the cluster keeps
    losing workers while receiving it)."""
    for attempt in range(1, SCATTER_TRIES + 1):
        try:
            return client.scatter(payload, broadcast=True, hash=False)
        except Exception as exc:
            if attempt == SCATTER_TRIES:
                raise UserError(
                    f"sweep: the cluster lost a worker while receiving scenario {name} "
                    f"({SCATTER_TRIES} attempts): {type(exc).__name__}: {exc}"
                ) from None
            client.wait_for_workers(1)
    raise AssertionError("unreachable")


def _gather(
    client: Any,
    todo: list[Cell],
    settings: CellSettings,
    bases: dict[str, Any],
    store: ResultStore,
    progress: bool,
) -> None:
    """Submit every cell, record each result as it completes."""
    payloads = {
        name: _broadcast(client, name, bases[name].payload)
        for name in dict.fromkeys(c.scenario for c in todo)
    }
    run = uuid.uuid4().hex[:8]  # a rerun's tasks never meet an earlier run's
    futures = {
        client.submit(
            run_cell, c, settings, payloads[c.scenario], key=f"cell-{c.key}-{run}", pure=False
        ): c
        for c in todo
    }
    failed = 0
    bar = tqdm(total=len(todo), unit="cell", desc="sweep", disable=not progress, file=sys.stderr)
    try:
        for fut in as_completed(list(futures)):
            cell = futures.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:
                row = failed_row(cell, exc, stuck_steps(client).get(str(fut.key)))
            fut.release()
            store.add(row)
            failed += row.get("status") != "ok"
            bar.update(1)
            if failed:
                bar.set_postfix_str(f"{failed} failed")
    finally:
        bar.close()
        if futures:
            client.cancel(list(futures))
