"""One paper scenario, run and measured: the function the reproduction's workers execute.

:func:`run_scenario` loads a scenario (an ``.ssp`` archive or a source folder), runs it
with the chosen backend and returns a :class:`ScenarioRun`: the ``metrics.json`` object
(deterministic content only) and the recorded series the report's figures need. This
module imports neither the report nor matplotlib, so a worker process starts with the
simulation alone.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from capsule_cosim.harness.master import Exchange
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.run.metrics import compute_metrics
from capsule_cosim.harness.run.session import judged_target
from capsule_cosim.harness.scenarios.catalogue import parse_name
from capsule_cosim.harness.ssp import load_scenario

KEPT_SERIES = (
    "time",
    "plant.theta",
    "estimator.theta_hat",
    "estimator.var_theta",
    "camera.theta_cam",
    "camera.frame",
    *(f"driver.i{k}" for k in range(1, 5)),
)
"""Recorded series returned by a worker (for the figures)."""


@dataclass(frozen=True)
class ScenarioRun:
    """What a worker sends back for one scenario.

    Attributes
    ----------
    name, strategy, maneuver, backend : str
        Identification.
    metrics : dict
        The ``metrics.json`` object (deterministic content).
    series : dict of str to ndarray
        The recorded series needed by the figures (s, rad, A).
    ref : float
        Target pitch ``theta_ref``, rad.
    control_start : float
        Control start ``t0``, s.
    preact : tuple of float or None
        Pre-actuation window, s.
    wall_s : float
        Wall-clock time of the simulation loop, s.
    sim_s : float
        Simulated time reached, s.
    error : str or None
        The failure that stopped the run.
    """

    name: str
    strategy: str
    maneuver: str
    backend: str
    metrics: dict[str, Any]
    series: dict[str, np.ndarray]
    ref: float
    control_start: float
    preact: tuple[float, float] | None
    wall_s: float
    sim_s: float
    error: str | None = None


_PROGRESS_QUEUE: Any = None


def init_worker(q: Any) -> None:
    """Pool initializer: the queue on which workers report (name, simulated time).

    Ctrl-C reaches every process of the terminal's group: the parent alone handles it
    (it stops the workers), so no worker prints a traceback of its own. The parent
    starts its workers with SIGINT blocked (:func:`capsule_cosim.harness.paper.reproduce.run_all`),
    so a Ctrl-C while this one starts up waits until it is ignored here. A worker whose
    parent is gone (killed with SIGKILL, say) ends itself instead of blocking forever
    on a queue nobody reads.
    """
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = q
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # discards a Ctrl-C held while starting
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    parent = multiprocessing.parent_process()
    if parent is None:  # not started by multiprocessing
        return

    def watch() -> None:
        # The parent's sentinel reads end-of-file once the parent is gone, even if it
        # went before this worker got here.
        parent.join()
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


@contextmanager
def workers_starting() -> Iterator[None]:
    """SIGINT blocked in this thread while a pool's workers start (its first submits).

    A worker inherits the signal mask of the thread that starts it, so a Ctrl-C that
    reaches the group while its interpreter starts up (before :func:`init_worker`
    ignores it) waits, and is then discarded; this process receives its own once the
    mask is restored.
    """
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool`` without waiting for its running tasks (an interruption, a failure).

    Its workers are terminated and the pool shut down. No future is cancelled: the
    terminated workers leave the pool broken, which fails the pending futures, whereas
    Python 3.11's pool fails in a thread of its own on a cancelled one.
    """
    for proc in list(pool._processes.values()):
        proc.terminate()
    pool.shutdown(wait=False)


def run_scenario(
    name: str,
    source: str,
    backend: str,
    stop_time: Fraction | None,
    progress: Callable[[str, float], None] | None = None,
    exchange: Exchange = "gauss-seidel",
) -> ScenarioRun:
    """Run one paper scenario and compute its metrics.

    Parameters
    ----------
    name : str
        Scenario name, e.g. ``mpc_cam30_0to30``.
    source : str
        Archive or source folder.
    backend : {'fmu', 'inprocess'}
        Slave backend.
    stop_time : Fraction or None
        Stop time, s (default: the scenario's).
    progress : callable or None
        Called with (name, simulated time in s); default: the pool's queue, if any.
    exchange : {'gauss-seidel', 'jacobi'}
        Data-exchange order of the master.

    Returns
    -------
    ScenarioRun
        The metrics and the recorded series; ``error`` set if the run failed part-way.
    """
    strategy, maneuver = parse_name(name)
    report: Callable[[float], None] | None = None
    if progress is not None:
        cb = progress

        def report(t: float) -> None:
            cb(name, t)

    elif _PROGRESS_QUEUE is not None:
        q = _PROGRESS_QUEUE

        def report(t: float) -> None:
            q.put((name, t))

    loaded = load_scenario(source, backend=backend)
    try:
        result = run_loaded(
            loaded, backend, stop_time=stop_time, progress=report, exchange=exchange
        )
        ref, t0 = judged_target(loaded, stop_time)
        ctl = loaded.scenario.component("controller")
        pre_i = float(ctl.parameter("preact_current", 0.0) or 0.0)  # type: ignore[arg-type]
        pre_d = float(ctl.parameter("preact_duration_s", 0.0) or 0.0)  # type: ignore[arg-type]
    finally:
        loaded.cleanup()
    data = result.data
    computed = compute_metrics(data, ref, t0) if data["time"].size else {}
    metrics: dict[str, Any] = {
        "scenario": name,
        "strategy": strategy,
        "maneuver": maneuver,
        "backend": backend,
        "exchange": exchange,
        **computed,
        "completed": result.error is None,
        "error": None if result.error is None else str(result.error),
    }
    return ScenarioRun(
        name=name,
        strategy=strategy,
        maneuver=maneuver,
        backend=backend,
        metrics=metrics,
        series={k: np.asarray(data[k]) for k in KEPT_SERIES if k in data},
        ref=ref,
        control_start=t0,
        preact=(t0 - pre_d, t0) if pre_i != 0.0 and pre_d > 0.0 else None,
        wall_s=result.wall_s,
        sim_s=result.sim_s,
        error=metrics["error"],
    )
