"""One cell of a sweep where it runs: build the scenario variant, run it, measure it.

:func:`run_cell` is the task a Dask worker executes (and what a direct run calls). The
scenario arrives as bytes (:class:`~capsule_cosim.harness.sweep.cells.Payload`) and is
extracted once per process into the worker's own folder. The variant is built in one
of two ways:

* ``override``: the scenario is loaded as it is and the cell's values replace the start
  values of its ``.ssv`` parameter sets and the values of its timed events;
* ``generate``: the paper scenario is generated again from its configuration
  (:func:`capsule_cosim.components.closed_loop.paper_config`) with the values replaced,
  so that the communication steps follow a changed rate, written as sources beside the
  extracted FMUs and loaded (and so checked) like any scenario.

Whatever fails (a bad value, a slave error, a crash of the run) is returned in the row,
never raised: the sweep records it and goes on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from distributed import get_worker

from capsule_cosim.components.closed_loop import paper_config, retarget
from capsule_cosim.harness.master import SlaveError, UserError
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.run.metrics import compute_metrics
from capsule_cosim.harness.run.session import judged_target
from capsule_cosim.harness.scenarios.catalogue import (
    paper_scenario,
    parse_name,
    scenario_from_config,
    with_start_values,
)
from capsule_cosim.harness.ssp import (
    LoadedScenario,
    Scenario,
    load_scenario,
    safe_extract,
    write_sources,
)
from capsule_cosim.harness.ssp.model import ParamValue
from capsule_cosim.harness.sweep.cells import Cell, Payload, find_event
from capsule_cosim.harness.sweep.spec import EVENT_PREFIX
from capsule_cosim.harness.workspace import process_folder, remove_process_folders

_EXTRACTED: dict[str, Path] = {}
"""Payload digest -> its extraction folder, in this process."""
_SCRATCH: list[Path] = []
"""This process's scratch folder (one entry once made)."""


@dataclass(frozen=True)
class CellSettings:
    """What every cell of a sweep shares.

    Attributes
    ----------
    stop_time : Fraction or None
        Stop time, s (None: the scenario's).
    backend : {'fmu', 'inprocess'}
        Slave backend.
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order.
    metrics : tuple of str
        Metrics to return.
    """

    stop_time: Fraction | None
    backend: str
    exchange: str
    metrics: tuple[str, ...]


def worker_name() -> str:
    """The Dask worker's address, or ``local`` outside a worker."""
    try:
        return str(get_worker().address)
    except ValueError:
        return "local"


def scratch() -> Path:
    """This process's scratch folder: inside the Dask worker's local directory if any."""
    if _SCRATCH and _SCRATCH[0].is_dir():
        return _SCRATCH[0]
    parent = None
    with contextlib.suppress(ValueError):
        parent = get_worker().local_directory
    folder = process_folder("capsule-cosim-sweep-", None if parent is None else Path(parent))
    _SCRATCH[:] = [folder]
    _EXTRACTED.clear()
    return folder


def release_scratch() -> None:
    """Remove this process's scratch folder and forget its extractions (also at exit)."""
    for folder in _SCRATCH:
        shutil.rmtree(folder, ignore_errors=True)
    _SCRATCH.clear()
    _EXTRACTED.clear()


def extracted(payload: Payload) -> Path:
    """The folder holding ``payload``'s files (extracted on first use in this process)."""
    folder = _EXTRACTED.get(payload.digest)
    if folder is not None and folder.is_dir():
        return folder
    root = scratch()
    folder = root / payload.digest[:16]
    archive = root / f"{payload.digest[:16]}.zip"
    archive.write_bytes(payload.data)
    try:
        if folder.exists():
            shutil.rmtree(folder)
        safe_extract(archive, folder)
    finally:
        archive.unlink()
    _EXTRACTED[payload.digest] = folder
    return folder


def generated_variant(name: str, values: Sequence[tuple[str, ParamValue]]) -> Scenario:
    """The paper scenario ``name`` generated with ``component.variable`` values replaced.

    Raises
    ------
    ValueError
        A value outside its parameter's range (the parameter dataclass's check).
    UserError
        A rate that a run refuses
        (:func:`~capsule_cosim.harness.scenarios.catalogue.check_rates`).
    """
    cfg = paper_config(*parse_name(name))
    changes: dict[str, dict[str, ParamValue]] = {}
    for target, value in values:
        comp, _, var = target.partition(".")
        if comp == "controller" and var == "theta_ref":
            cfg = retarget(cfg, float(value))
        else:
            changes.setdefault(comp, {})[var] = value
    for comp, fields in changes.items():
        cfg = dataclasses.replace(cfg, **{comp: dataclasses.replace(getattr(cfg, comp), **fields)})
    return scenario_from_config(name, cfg, paper_scenario(name).description)


def override(loaded: LoadedScenario, values: Sequence[tuple[str, ParamValue]]) -> LoadedScenario:
    """``loaded`` with the start values and event values of ``values`` replaced (in place)."""
    loaded.scenario = overridden(loaded.scenario, values)
    return loaded


def overridden(s: Scenario, values: Sequence[tuple[str, ParamValue]]) -> Scenario:
    """``s`` with the start values and event values of ``values`` replaced, and the
    communication steps that follow a changed rate
    (:func:`~capsule_cosim.harness.scenarios.catalogue.with_start_values`).

    Raises
    ------
    UserError
        A value that the scenario's components or rates refuse.
    """
    events = list(s.events)
    params: dict[str, dict[str, ParamValue]] = {}
    for target, value in values:
        if target.startswith(EVENT_PREFIX):
            i = find_event(events, target, f"scenario {s.name}")
            events[i] = dataclasses.replace(events[i], value=float(value))
        else:
            comp, _, var = target.partition(".")
            params.setdefault(comp, {})[var] = value
    with_events = dataclasses.replace(s, events=tuple(events))
    return with_start_values(with_events, params)


def build_variant(cell: Cell, root: Path, backend: str, work: Path) -> LoadedScenario:
    """The cell's scenario, loaded and checked, from the base extracted at ``root``.

    A generated variant is written into ``work`` with the base's FMUs linked beside it.
    """
    if cell.mode == "override":
        return override(load_scenario(root, backend=backend), cell.values)
    scenario = generated_variant(cell.scenario, cell.values)
    write_sources(scenario, work)
    for c in scenario.components:
        fmu = root / c.source
        if fmu.is_file() and not (work / c.source).exists():
            (work / c.source).parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(fmu, work / c.source)
            except OSError:
                shutil.copyfile(fmu, work / c.source)
    return load_scenario(work, backend=backend)


HANG_TOPIC = "capsule-cosim-stuck-step"
"""Dask event topic on which a worker ended by a stuck step names its task and the hang
(message ``{"task": key, "error": line}``; read by the sweep's runner)."""
HANG_FLUSH_S = 0.5
"""Wall time (s) a worker ended by a stuck step leaves its event to reach the scheduler
(Dask sends a worker's messages in batches every few milliseconds)."""


def stuck_step_reporter() -> Callable[[str], None] | None:
    """What publishes a stuck step of the task this thread runs (None outside a task).

    Called in the task's thread: the watchdog's thread, which calls the result, has
    neither the worker nor the task (:func:`distributed.get_worker` is thread-local).
    The line goes out on :data:`HANG_TOPIC` as ``{"task": key, "error": line}``.
    """
    try:
        worker = get_worker()
        task = str(worker.get_current_task())
    except (ValueError, KeyError):
        return None

    def publish(line: str) -> None:
        worker.log_event(HANG_TOPIC, {"task": task, "error": line})

    return publish


def end_worker(publish: Callable[[str], None] | None, error: SlaveError) -> None:
    """End this process: a cell's step that ignored the watchdog holds its thread for ever.

    Called from the watchdog's thread. The hang is published first
    (:func:`stuck_step_reporter`), so the sweep records it in the cell's row; the Dask
    nanny starts a new worker, and the cell, if Dask runs it again elsewhere, fails as
    a lost worker's after Dask's retries.
    """
    print(f"capsule-cosim sweep worker: {error}; ending this worker", file=sys.stderr)
    sys.stderr.flush()
    if publish is not None:
        with contextlib.suppress(Exception):  # the process ends whatever happens here
            publish(str(error))
            time.sleep(HANG_FLUSH_S)
    remove_process_folders()
    os._exit(1)


def describe(exc: BaseException) -> str:
    """One line for a failure: the message of a user or slave error, else type and message."""
    if isinstance(exc, UserError | SlaveError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def run_cell(cell: Cell, settings: CellSettings, payload: Payload) -> dict[str, Any]:
    """Run one cell; the row of the results table (the failure recorded in it, if any).

    Parameters
    ----------
    cell : Cell
        What to run.
    settings : CellSettings
        Stop time, backend, exchange order and metrics.
    payload : Payload
        The base scenario's bytes.

    Returns
    -------
    dict
        The cell's identification, the metrics (None when failed), ``status`` ('ok' or
        'failed'), ``error``, ``wall_time_s`` (simulation loop), ``cell_time_s``
        (everything), ``sim_time_s`` (simulated time reached) and ``worker``.
    """
    start = time.perf_counter()
    row: dict[str, Any] = cell.identification()
    row.update(dict.fromkeys(settings.metrics))
    row.update(status="failed", error=None, wall_time_s=None, sim_time_s=None)
    work = None
    try:
        root = extracted(payload)
        work = Path(tempfile.mkdtemp(prefix=f"cell-{cell.key[:8]}-", dir=scratch()))
        loaded = build_variant(cell, root, settings.backend, work / "scenario")
        try:
            result = run_loaded(
                loaded,
                settings.backend,
                stop_time=settings.stop_time,
                exchange=settings.exchange,
                on_stuck=functools.partial(end_worker, stuck_step_reporter()),
            )
            ref, t0 = judged_target(loaded, settings.stop_time)
        finally:
            loaded.cleanup()
        row.update(wall_time_s=result.wall_s, sim_time_s=result.sim_s)
        if result.error is not None:
            row["error"] = describe(result.error)
        else:
            metrics = compute_metrics(result.data, ref, t0)
            row.update({m: metrics[m] for m in settings.metrics}, status="ok")
    except Exception as exc:
        row["error"] = describe(exc)
    finally:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)
    row.update(cell_time_s=time.perf_counter() - start, worker=worker_name())
    return row
