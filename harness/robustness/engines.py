"""The paper scenarios in other engines: libcosim and FMPy's SSP simulator, beside this master.

Both peers read the same ``.ssp`` archive: libcosim through its own SSP loader
(``CosimExecution.from_ssp_file``, the OSP step-size annotations), FMPy through
``fmpy.ssp.simulate_ssp`` with the ``.ssv`` values as its parameter set and one global
step. Both exchange Jacobi-style, so this master is run with Jacobi exchange beside
its default Gauss-Seidel. The settling time of each is computed from its pitch record
by the same rule (:func:`capsule_cosim.harness.run.metrics.settling_time`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from capsule_cosim.harness.bench.fmpy_ssp import simulate_with_fmpy
from capsule_cosim.harness.bench.libcosim import run_libcosim
from capsule_cosim.harness.master import to_fraction
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG, settling_time
from capsule_cosim.harness.run.session import judged_target
from capsule_cosim.harness.ssp import load_scenario

ENGINES = ("gauss-seidel", "jacobi", "libcosim", "fmpy")


def pitch_record(archive: Path, engine: str, stop: float) -> tuple[np.ndarray, np.ndarray]:
    """(time s, plant pitch rad) of ``archive`` run to ``stop`` s by ``engine``."""
    if engine == "libcosim":
        _, trace = run_libcosim(archive, stop)
        return trace[0], trace[1]
    if engine == "fmpy":
        rec = simulate_with_fmpy(archive, stop)
        # FMPy stamps row t with the outputs of t + h (its one global step).
        t = np.asarray(rec["time"], dtype=float)
        return t + (t[1] - t[0]), np.asarray(rec["plant.theta"], dtype=float)
    loaded = load_scenario(archive, backend="fmu")
    try:
        result = run_loaded(
            loaded,
            "fmu",
            stop_time=to_fraction(stop),
            exchange=engine,  # type: ignore[arg-type]
        )
    finally:
        loaded.cleanup()
    if result.error is not None:
        raise result.error
    return result.data["time"], result.data["plant.theta"]


def settling_of(archive: Path, engine: str, stop: float) -> float | None:
    """Settling time (s from control start; None: not settled) of one engine's run."""
    loaded = load_scenario(archive, backend="fmu")
    try:
        ref, t0 = judged_target(loaded, to_fraction(stop))
    finally:
        loaded.cleanup()
    t, theta = pitch_record(archive, engine, stop)
    ts = settling_time(t, theta, ref, math.radians(SETTLING_BAND_DEG), t0)
    return None if ts is None else float(ts)
