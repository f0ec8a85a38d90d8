"""One closed-loop case through the master, in-process, with a chosen exchange order.

A case is a :class:`capsule_cosim.components.closed_loop.LoopConfig` (the paper's
cases with any parameter changed); it is turned into a scenario by the same generator
as the paper's eight, written to a temporary folder and run by the master with the
in-process backend, so the case runs exactly as a scenario would.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capsule_cosim.components.closed_loop import LoopConfig
from capsule_cosim.harness.master import Exchange, to_fraction
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.run.metrics import compute_metrics
from capsule_cosim.harness.run.session import judged_target
from capsule_cosim.harness.scenarios.catalogue import scenario_from_config
from capsule_cosim.harness.ssp import load_scenario, write_sources


@dataclass(frozen=True)
class CaseResult:
    """Metrics of one case.

    Attributes
    ----------
    settling_time_s : float or None
        Settling time from control start, s (None: not settled in the run).
    metrics : dict
        Every metric of :func:`capsule_cosim.harness.run.metrics.compute_metrics`.
    data : dict of str to ndarray
        The recorded series (``time`` first; s, SI units).
    """

    settling_time_s: float | None
    metrics: dict[str, Any]
    data: dict[str, np.ndarray]


def run_case(
    cfg: LoopConfig,
    stop_time: float = 20.0,
    exchange: Exchange = "gauss-seidel",
    name: str = "case",
) -> CaseResult:
    """Run ``cfg`` for ``stop_time`` s through the master (in-process backend)."""
    scenario = scenario_from_config(name, cfg, f"case {name}")
    with tempfile.TemporaryDirectory(prefix="capsule-cosim-case-") as tmp:
        folder = Path(tmp) / name
        write_sources(scenario, folder)
        loaded = load_scenario(folder, backend="inprocess")
        try:
            result = run_loaded(
                loaded,
                "inprocess",
                stop_time=to_fraction(stop_time),
                exchange=exchange,
            )
            ref, t0 = judged_target(loaded, to_fraction(stop_time))
        finally:
            loaded.cleanup()
    if result.error is not None:
        raise result.error
    metrics = compute_metrics(result.data, ref, t0)
    ts = metrics.get("settling_time_s")
    return CaseResult(
        None if ts is None or not math.isfinite(ts) else float(ts), metrics, result.data
    )
