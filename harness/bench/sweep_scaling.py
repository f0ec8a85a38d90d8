"""Sweep scaling: a 16-cell sweep on one and on two Dask workers, against direct runs.

The sweep is :data:`CELLS` seed pairs of one paper scenario (every cell the same work).
Timings of the same cells:

* **direct** and **task**, paired: each cell run by
  :func:`capsule_cosim.harness.sweep.run_cell` in this process (what ``capsule-cosim
  run`` does per cell: load, run, measure), then at once as one task on a one-worker
  cluster (submitted, run, its row returned), so that both see the same load;
* **1 worker** and **2 workers**: :func:`capsule_cosim.harness.sweep.run_sweep` on a
  local cluster of that many worker processes, the whole Dask path of the cells
  (scenario shipped as bytes, tasks, results gathered and written as Parquet and CSV:
  ``run_s``).

Each process runs one cell before the timing starts (imports, extraction), so the
figures are those of a long sweep; the cluster's start-up and the sweep's one-off
preparation (resolving and loading the scenario, ``prepare_s``) are reported apart.
Goals:
two workers give at least :data:`SPEEDUP_GOAL` times the throughput of one, and the
Dask path costs at most :data:`OVERHEAD_GOAL` per task over a direct run.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from capsule_cosim.harness.bench.machine import load_average
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.sweep import (
    CellSettings,
    dask_client,
    expand,
    prepare_bases,
    read_results,
    run_cell,
    run_sweep,
    spec_from_dict,
)
from capsule_cosim.harness.sweep.spec import SweepSpec
from capsule_cosim.harness.sweep.worker import release_scratch

CELLS = 16
"""Cells of the measured sweep."""
STOP_S = 20.0
"""Stop time of each cell, s (the paper's trial)."""
QUICK_STOP_S = 1.0
"""The same for ``bench --quick``, s."""
SPEEDUP_GOAL = 1.8
"""Throughput of two workers over one, at least."""
OVERHEAD_GOAL = 0.10
"""Extra wall time per task of the Dask path over a direct run, at most (fraction)."""


def _quiet(_: str) -> None:
    """Discard the sweep's log lines."""


def scaling_spec(scenario: str, stop_s: float, cells: int = CELLS) -> SweepSpec:
    """``cells`` seed pairs of ``scenario`` for ``stop_s`` s each."""
    pairs = [[2 * k + 1, 2 * k + 2] for k in range(cells)]
    data = {"scenario": scenario, "stop_time": stop_s, "seeds": {"values": pairs}}
    return spec_from_dict(data, Path(f"sweep_scaling_{scenario}.toml"))


def _paired(client: Any, spec: SweepSpec) -> tuple[list[float], list[float]]:
    """Each cell run directly here, then as one task on ``client``'s worker: wall times, s.

    Taking the two runs of a cell one right after the other lets both see the same
    load from the rest of the machine.
    """
    bases = prepare_bases(spec, _quiet)
    settings = CellSettings(spec.stop_time, spec.backend, spec.exchange, spec.metrics)
    direct, dask = [], []
    for cell in expand(spec, bases):
        payload = bases[cell.scenario].payload
        t0 = time.perf_counter()
        here = run_cell(cell, settings, payload)
        t1 = time.perf_counter()
        there = client.submit(run_cell, cell, settings, payload, pure=False).result()
        t2 = time.perf_counter()
        if here["status"] != "ok" or there["status"] != "ok":
            raise UserError(f"sweep scaling: a run failed: {here['error'] or there['error']}")
        direct.append(t1 - t0)
        dask.append(t2 - t1)
    return direct, dask


def _timed_sweep(spec: SweepSpec, workers: int, paired: bool = False) -> dict[str, Any]:
    """Start a local cluster of ``workers``, warm every process, time the sweep.

    With ``paired``, first time each cell directly and as a task (:func:`_paired`).
    """
    bases = prepare_bases(spec, _quiet)
    first = expand(spec, bases)[0]
    base = bases[first.scenario]
    settings = CellSettings(spec.stop_time, spec.backend, spec.exchange, spec.metrics)
    run_cell(first, settings, base.payload)  # warm this process
    t0 = time.perf_counter()
    out: dict[str, Any] = {}
    with (
        tempfile.TemporaryDirectory(prefix="cosim-bench-sweep-") as tmp,
        dask_client(workers=workers, dashboard_address=":0") as client,
    ):
        out["cluster_start_s"] = time.perf_counter() - t0
        warm = [
            client.submit(run_cell, first, settings, base.payload, workers=[w], pure=False)
            for w in client.scheduler_info(n_workers=-1)["workers"]
        ]
        client.gather(warm)  # one cell on every worker first
        if paired:
            out["direct_s"], out["task_s"] = _paired(client, spec)
        outcome = run_sweep(spec, Path(tmp), client=client, log=_quiet)
        rows = read_results(Path(tmp)).to_pylist()
    if outcome.failed or outcome.ran != len(rows):
        errors = sorted({str(r["error"]) for r in rows if r["status"] != "ok"})
        raise UserError(f"sweep scaling: {outcome.failed} cell(s) failed: {'; '.join(errors)}")
    out.update(
        run_s=outcome.run_s,
        prepare_s=outcome.prepare_s,
        cells_s=sum(r["cell_time_s"] for r in rows),
        workers_used=len({r["worker"] for r in rows}),
        cells_per_s=len(rows) / outcome.run_s,
    )
    return out


def bench_sweep_scaling(scenario: str, quick: bool = False, cells: int = CELLS) -> dict[str, Any]:
    """Throughput of a sweep on one and two workers, and the Dask path's cost per task.

    Parameters
    ----------
    scenario : str
        Paper scenario name of every cell.
    quick : bool
        Use :data:`QUICK_STOP_S` instead of :data:`STOP_S`.
    cells : int
        Cells of the sweep.

    Returns
    -------
    dict
        The ``sweep_scaling_2_workers`` entry of ``bench.json``: stop time, cells; per
        worker count the sweep's wall time (``run_s``), its preparation, the cluster's
        start and the throughput (cells/s); the speedup of two workers over one; per
        cell the direct and the one-task wall times (s) and the median of their ratio
        less one (``overhead_per_task``); the time per task outside the cells on one
        worker (scheduling, shipping, gathering, writing; s); the load averages and
        the goals.
    """
    stop = QUICK_STOP_S if quick else STOP_S
    spec = scaling_spec(scenario, stop, cells)
    print(f"bench: sweep scaling, {cells} x {stop:g} s on 1 and 2 workers", file=sys.stderr)
    load_start = load_average()
    try:
        one = _timed_sweep(spec, 1, paired=True)
        two = _timed_sweep(spec, 2)
    finally:
        release_scratch()  # the direct runs' folder (the CLI may exit without atexit)
    direct, task = one.pop("direct_s"), one.pop("task_s")
    speedup = one["run_s"] / two["run_s"]
    overhead = statistics.median(t / d for t, d in zip(task, direct, strict=True)) - 1.0
    return {
        "scenario": scenario,
        "cells": cells,
        "stop_time_s": stop,
        "direct_s_per_cell": statistics.median(direct),
        "task_s_per_cell": statistics.median(task),
        "workers_1": one,
        "workers_2": two,
        "speedup_2_over_1": speedup,
        "overhead_per_task": overhead,
        "outside_cell_s_per_task": (one["run_s"] - one["cells_s"]) / cells,
        "load_average_start": load_start,
        "load_average_end": load_average(),
        "goal_speedup_min": SPEEDUP_GOAL,
        "goal_overhead_max": OVERHEAD_GOAL,
        "speedup_met": speedup >= SPEEDUP_GOAL,
        "overhead_met": overhead <= OVERHEAD_GOAL,
    }
