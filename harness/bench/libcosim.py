"""The libcosim peer of ``capsule-cosim bench``: the same ``.ssp`` through libcosimpy.

libcosim's SSP loader (``CosimExecution.from_ssp_file``) reads the archive itself:
the base step from ``ssd:DefaultExperiment``'s ``osp:FixedStepAlgorithm/@baseStepSize``,
each component's rate from its ``osp:StepSizeHint`` (decimation = hint / base step)
and the ``.ssv`` parameter bindings; it ignores the stop time, which the caller
gives. :func:`osp_step_hints` reads the same annotations with this project's reader
(:func:`capsule_cosim.harness.ssp.read_ssp`) so that the benchmark can record them,
and :func:`run_libcosim` checks from the recorded samples that the controller really
stepped at its hint.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from capsule_cosim.harness.ssp import read_ssp

PLANT, PITCH_VAR = "plant", "theta"
CONTROLLER, COMMAND_VAR = "controller", "u1"


def osp_step_hints(archive: Path) -> tuple[float | None, dict[str, float | None]]:
    """(base step s, {component: StepSizeHint s}) as written in the archive's SSD.

    Parameters
    ----------
    archive : Path
        ``.ssp`` archive.

    Returns
    -------
    base : float or None
        ``baseStepSize`` of the OSP fixed-step algorithm (None if absent).
    hints : dict of str to float or None
        Each component's ``osp:StepSizeHint`` value (None if absent: the base step).
    """
    doc = read_ssp(archive)
    base = float(doc.base_step) if doc.base_step else None
    hints = {c.name: float(c.step_size_hint) if c.step_size_hint else None for c in doc.components}
    return base, hints


def _reference(execution: Any, index: int, name: str) -> int:
    for v in execution.slave_variables(index):
        vname = v.name.decode() if isinstance(v.name, bytes) else str(v.name)
        if vname == name:
            return int(v.reference)
    raise KeyError(f"libcosim: slave {index} has no variable {name!r}")


def run_libcosim(archive: Path, stop: float) -> tuple[dict[str, Any], np.ndarray]:
    """Load the archive with libcosim, simulate to ``stop`` s, return (results, [time, theta]).

    Parameters
    ----------
    archive : Path
        ``.ssp`` archive (the same file the master runs).
    stop : float
        Stop time, s.

    Raises
    ------
    ImportError
        libcosimpy is not installed (the bench records null with the reason).
    RuntimeError
        The execution could not be created or failed.
    """
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    base, hints = osp_step_hints(archive)
    t0 = time.perf_counter()
    ex = CosimExecution.from_ssp_file(str(archive))
    setup = time.perf_counter() - t0
    ip = ex.slave_index_from_instance_name(PLANT)
    ic = ex.slave_index_from_instance_name(CONTROLLER)
    ref_theta = _reference(ex, ip, PITCH_VAR)
    ref_u = _reference(ex, ic, COMMAND_VAR)
    n_base = round(stop / base) if base else round(stop / 1e-3)
    # The default time-series observer keeps only the last 10000 samples: size it.
    obs = CosimObserver.create_time_series(buffer_size=n_base + 16)
    ex.add_observer(obs)
    obs.start_time_series(ip, ref_theta, CosimVariableType.REAL)
    obs.start_time_series(ic, ref_u, CosimVariableType.REAL)
    c1 = time.process_time()
    t1 = time.perf_counter()
    ok = ex.simulate_until(round(stop * 1e9))
    wall = time.perf_counter() - t1
    cpu = time.process_time() - c1
    status = ex.status()
    if not ok:
        raise RuntimeError(f"libcosim simulate_until failed: {status}")
    tp, _, theta = obs.time_series_real_samples(ip, ref_theta, 0, n_base + 2)
    tc, _, _ = obs.time_series_real_samples(ic, ref_u, 0, n_base + 2)
    t_plant = np.asarray(tp, dtype=float) / 1e9
    t_ctl = np.asarray(tc, dtype=float) / 1e9
    ctl_step = float(np.median(np.diff(t_ctl))) if t_ctl.size > 1 else None
    steps = {}
    for name, h in hints.items():
        h_eff = h if h is not None else base
        steps[name] = round(stop / h_eff) if h_eff else None
    res: dict[str, Any] = {
        "engine": "libcosim",
        "wall_s": wall,
        "cpu_s": cpu,
        "setup_s": setup,
        "sim_s": float(status.current_time) * 1e-9,
        "base_step_s": base,
        "step_size_hints_s": hints,
        "observed_controller_step_s": ctl_step,
        "observed_plant_samples": int(t_plant.size),
        "total_component_steps": int(sum(v for v in steps.values() if v)),
        "loaded_by": "CosimExecution.from_ssp_file (libcosim's own SSP loader)",
    }
    # Release the execution before returning (its destructor frees the FMUs).
    del obs, ex
    return res, np.vstack([t_plant, np.asarray(theta, dtype=float)])
