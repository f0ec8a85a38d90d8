"""One recorded run: load a scenario, run it, write results.csv, metrics.json, trajectory.png.

``results.csv`` is written by the master as the run goes; ``metrics.json`` holds the
closed-loop metrics (:mod:`capsule_cosim.harness.run.metrics`) with the run's wall-clock
figures and its completion status, and is written even when the run fails part-way.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from capsule_cosim.harness.master import Exchange
from capsule_cosim.harness.run.assemble import RunResult, run_loaded
from capsule_cosim.harness.run.figures import plot_trajectory
from capsule_cosim.harness.run.metrics import compute_metrics
from capsule_cosim.harness.ssp import LoadedScenario, load_scenario

DEFAULT_TARGET_RAD = math.radians(30.0)
"""Target when a scenario has no controller (the paper's 30 deg)."""


def controller_settings(loaded: LoadedScenario) -> tuple[float, float]:
    """(target theta_ref in rad, control start in s) from the controller's start values."""
    s = loaded.scenario
    try:
        ctl = s.component("controller")
    except KeyError:
        return DEFAULT_TARGET_RAD, 0.0
    ref = ctl.parameter("theta_ref")
    start = ctl.parameter("control_start_s")
    return (
        float(ref) if ref is not None else DEFAULT_TARGET_RAD,  # type: ignore[arg-type]
        float(start) if start is not None else 0.0,  # type: ignore[arg-type]
    )


@dataclass(frozen=True)
class RecordedRun:
    """What :func:`record_run` produced.

    Attributes
    ----------
    name : str
        Scenario name.
    result : RunResult
        The master's result (data, wall time, error).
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
    """
    loaded = load_scenario(path, backend=backend)
    try:
        name = loaded.scenario.name
        out = out or Path("results") / name
        out.mkdir(parents=True, exist_ok=True)
        result = run_loaded(
            loaded,
            backend,
            stop_time=stop_time,
            progress=progress,
            csv_path=out / "results.csv",  # type: ignore[arg-type]
            exchange=exchange,
        )
        ref, t0 = controller_settings(loaded)
        metrics = compute_metrics(result.data, ref, t0) if result.data["time"].size else {}
        metrics.update(
            scenario=name,
            backend=backend,
            exchange=exchange,
            wall_time_s=result.wall_s,
            real_time_factor=result.real_time_factor,
            completed=result.error is None,
            error=None if result.error is None else str(result.error),
        )
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        if plot and result.data["time"].size:
            plot_trajectory(result.data, out / "trajectory.png", f"{name} ({backend})", ref)
        return RecordedRun(name, result, metrics, out)
    finally:
        loaded.cleanup()
