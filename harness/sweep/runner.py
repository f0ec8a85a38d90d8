"""Run a sweep on Dask distributed: a local cluster of processes, or a cluster by address.

Each cell is one task (:func:`capsule_cosim.harness.sweep.worker.run_cell`). By default
the tasks run on a :class:`distributed.LocalCluster` of worker *processes* with one
thread each: the pythonfmu FMUs of a run share their process's interpreter (its
``sys.modules`` and its GIL), so two runs must never share a process. With a scheduler
address the tasks run on that cluster. The base scenarios travel to the workers as
bytes (scattered once to every worker) and are extracted in each worker's own folder,
so a worker needs the package installed but not this machine's files.

Results are gathered as they complete and written at once
(:class:`capsule_cosim.harness.sweep.table.ResultStore`); cells already in the output
folder are skipped, a failed cell is recorded with its error and the sweep goes on.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import dask
from distributed import Client, LocalCluster, as_completed
from tqdm import tqdm

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.resolve import log_stderr
from capsule_cosim.harness.sweep.cells import Cell, columns, expand, prepare_bases
from capsule_cosim.harness.sweep.spec import SweepSpec
from capsule_cosim.harness.sweep.table import ResultStore
from capsule_cosim.harness.sweep.worker import CellSettings, run_cell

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
    if scheduler is not None:
        if workers is not None:
            raise UserError("--workers applies to the local cluster; omit it with --scheduler")
        try:
            client = Client(scheduler, timeout="20s")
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
    if n < 1:
        raise UserError(f"--workers {n}: must be at least 1")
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


def failed_row(cell: Cell, exc: BaseException) -> dict[str, Any]:
    """The row of a cell whose task did not return (a worker lost, a task cancelled)."""
    return {
        **cell.identification(),
        "status": "failed",
        "error": f"{type(exc).__name__}: {exc}",
    }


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
) -> SweepOutcome:
    """Run the cells of ``spec`` not yet in ``out`` and write the results table there.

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

    Raises
    ------
    UserError
        A bad spec entry, a scenario that does not load, a value a cell cannot take,
        or an output folder holding a sweep with other settings.
    """
    t0 = time.perf_counter()
    bases = prepare_bases(spec, log)
    cells = expand(spec, bases)
    store = ResultStore(out, columns(spec, bases), _settings(spec))
    digests = {name: b.payload.digest for name, b in bases.items()}
    done = store.open(digests)
    changed = [n for n, d in store.previous.get("scenarios", {}).items() if digests.get(n, d) != d]
    if changed and done:
        log(
            f"note: {', '.join(changed)} changed since earlier cells in {out} ran (other "
            "FMU or scenario bytes); those cells are kept, use another --out to run them again"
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
            context = contextlib.nullcontext(client) if client is not None else None
            with context or dask_client(scheduler, workers, dashboard_address) as c:
                dashboard = str(c.dashboard_link)
                n_workers = len(c.scheduler_info(n_workers=-1).get("workers", {}))
                log(f"{dashboard_line(c)}; {n_workers} worker(s)")
                _gather(c, todo, settings, bases, store, progress)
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
        name: client.scatter(bases[name].payload, broadcast=True, hash=False)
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
                row = failed_row(cell, exc)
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
