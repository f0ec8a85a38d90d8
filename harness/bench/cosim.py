"""Co-simulation speed: every engine on one archive, interleaved, summarised.

Each run is a fresh interpreter (:mod:`capsule_cosim.harness.bench.engines`); the
engines are interleaved repetition by repetition so that a change of machine load
hits them alike. Wall times are medians of the repetitions. The master overhead per
component step is the instrumented FMU run's loop time less the time inside the FMU
calls and less the wrappers' own cost, over the component steps taken; two
cross-checks are kept (across runs, and the same master with no-op slaves).
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.resolve import resolve
from capsule_cosim.harness.workspace import SOURCE_ROOT

COSIM_ENGINES = (
    "master_fmu",
    "master_fmu_timed",
    "master_inprocess",
    "master_noop",
    "libcosim",
    "fmpy_ssp",
)
"""Engines of each repetition, in their interleaved order."""
PEERS = ("libcosim", "fmpy_ssp")
"""The other engines (skipped with ``--no-peers``)."""
WORKER_TIMEOUT_S = 900.0
"""Longest one engine run may take, s."""
WORKER = "capsule_cosim.harness.bench.engines"


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def resolve_archive(scenario: str) -> Path:
    """The ``.ssp`` archive of a scenario name or path (built or packed if missing or stale).

    The build's lines go to stderr, with the bench's progress: stdout is the report.
    """
    archive = resolve(scenario, "fmu")
    if archive.is_dir():
        raise UserError(f"file {scenario}: bench needs a .ssp archive, not a folder")
    return archive.resolve()


def run_worker(engine: str, archive: Path, stop: float, prefix: Path) -> dict[str, Any]:
    """One engine run in a fresh interpreter; its results, or ``{'error': ...}``.

    Parameters
    ----------
    engine : str
        One of :data:`capsule_cosim.harness.bench.engines.ENGINES`.
    archive : Path
        The ``.ssp`` archive.
    stop : float
        Stop time, s.
    prefix : Path
        Output files ``PREFIX.json`` and ``PREFIX.npz`` (and ``PREFIX.prof.txt``).
    """
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", WORKER, engine, str(archive), repr(stop), str(prefix)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd, cwd=SOURCE_ROOT, env=env, capture_output=True, text=True, timeout=WORKER_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        return {"engine": engine, "error": f"timed out after {WORKER_TIMEOUT_S:g} s"}
    process_s = time.perf_counter() - t0
    result_file = prefix.with_suffix(".json")
    if not result_file.is_file():
        tail = (proc.stderr or "").strip().splitlines()[-3:]
        return {
            "engine": engine,
            "error": f"worker exited with status {proc.returncode} without results: "
            + " | ".join(tail),
        }
    res: dict[str, Any] = json.loads(result_file.read_text())
    res["process_s"] = process_s
    if proc.returncode not in (0, 3):  # results written, then a crash at teardown
        res["exit_status"] = proc.returncode
    return res


def load_trajectory(prefix: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(time s, pitch rad) written by a worker run, or None if there is none."""
    f = prefix.with_suffix(".npz")
    if not f.is_file():
        return None
    with np.load(f) as z:
        t, th = np.asarray(z["time"]), np.asarray(z["theta"])
    return (t, th) if t.size else None


def max_pitch_diff_deg(
    ref: tuple[np.ndarray, np.ndarray],
    other: tuple[np.ndarray, np.ndarray],
    t_max: float | None = None,
) -> float | None:
    """Largest |pitch difference|, deg, at the reference's times within the other's span.

    The other trajectory is linearly interpolated at the reference's sample times
    (all engines here sample every 1 ms, so it is a point-by-point comparison).

    Parameters
    ----------
    ref, other : (ndarray, ndarray)
        (time s, theta rad).
    t_max : float, optional
        Compare only up to this time, s.
    """
    t, th = ref
    to, tho = other
    mask = (t >= to[0] - 1e-12) & (t <= to[-1] + 1e-12)
    if t_max is not None:
        mask &= t <= t_max + 1e-12
    if not mask.any():
        return None
    diff = th[mask] - np.interp(t[mask], to, tho)
    return float(np.degrees(np.max(np.abs(diff))))


def median_of(xs: Sequence[float]) -> float | None:
    """The median of ``xs``, None for no values."""
    return float(statistics.median(xs)) if xs else None


def ratio_of(a: float | None, b: float | None) -> float | None:
    """``a / b``, None when either is missing or ``b`` is 0."""
    return a / b if a is not None and b else None


COPIED_KEYS = (
    "fmu_calls",
    "timer_ns",
    "component_step_s",
    "base_step_s",
    "step_size_hints_s",
    "observed_controller_step_s",
    "loaded_by",
    "note",
    "step_s",
    "exit_status",
    "fmu_calls_by_slave",
    "raw_ctypes_call_ns",
    "empty_fmu_call_us",
)
"""Keys of an engine's median run (by wall time) copied into its summary: its call
profile then matches the summary's median wall time (of an even number of repetitions,
whose median lies between two runs, the lower middle run's profile)."""


def summarize_engine(runs: Sequence[dict[str, Any]], stop: float) -> dict[str, Any]:
    """Median wall and set-up times of an engine's repetitions.

    Parameters
    ----------
    runs : sequence of dict
        The results of :func:`run_worker` (failed runs hold ``error``).
    stop : float
        Simulated time, s.

    Returns
    -------
    dict
        ``wall_s`` (None with ``error`` when no run succeeded), ``rtf`` = stop / median
        wall time, the fastest run's ``rtf_best``, ``rtf_cpu`` from the CPU time, ...
    """
    ok = [r for r in runs if "error" not in r]
    errors = [r["error"] for r in runs if "error" in r]
    if not ok:
        return {"wall_s": None, "error": errors[0] if errors else "not run"}
    walls = [float(r["wall_s"]) for r in ok]
    wall = median_of(walls)
    out: dict[str, Any] = {
        "wall_s": wall,
        "wall_s_runs": walls,
        "setup_s": median_of([float(r.get("setup_s", 0.0)) for r in ok]),
        "rtf": stop / wall if wall else None,
        "component_steps": ok[0].get("total_component_steps"),
        "reps": len(ok),
    }
    if errors:
        out["failed_runs"] = errors
    out["wall_s_min"] = min(walls)
    out["rtf_best"] = stop / min(walls) if min(walls) > 0 else None
    for key in ("total_s", "fmu_call_s", "cpu_s"):
        vals = [float(r[key]) for r in ok if key in r]
        if vals:
            out[key] = median_of(vals)
            out[f"{key}_runs"] = vals
    if out.get("cpu_s"):
        out["rtf_cpu"] = stop / out["cpu_s"]
    median_run = sorted(ok, key=lambda r: float(r["wall_s"]))[(len(ok) - 1) // 2]
    for key in COPIED_KEYS:
        if key in median_run:
            out[key] = median_run[key]
    if isinstance(median_run.get("component_steps"), dict):
        out["steps_per_component"] = median_run["component_steps"]
    return out


def _overhead(
    runs: dict[str, list[dict[str, Any]]], summary: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """Master overhead per component step, us, and its cross-checks."""
    fmu = summary["master_fmu"]
    steps = fmu.get("component_steps") or None
    overhead = cross = fmu_call_us = instr_cost = None
    timed = [r for r in runs["master_fmu_timed"] if "fmu_call_s" in r]
    if timed and steps:
        # Same run: its wall time less the time inside the FMU calls and less the
        # wrappers' own cost outside their intervals (calibrated on a trivial C call).
        overhead = median_of(
            [(r["wall_s"] - r["fmu_call_s"] - r.get("wrapper_s", 0.0)) / steps * 1e6 for r in timed]
        )
        fmu_call_us = median_of([r["fmu_call_s"] / steps * 1e6 for r in timed])
        instr_cost = median_of(
            [r["wrapper_outside_ns"] + r["timer_ns"] for r in timed if "wrapper_outside_ns" in r]
        )
        if fmu.get("wall_s"):
            inside = median_of([r["fmu_call_s"] for r in timed])
            cross = (fmu["wall_s"] - (inside or 0.0)) / steps * 1e6
    noop = summary["master_noop"]
    noop_us = noop["wall_s"] / steps * 1e6 if noop.get("wall_s") and steps else None
    return {
        "overhead_us_per_step": overhead,
        "overhead": {
            "method": (
                "instrumented FMU-backend run: every raw FMU call (fmi2Set*/fmi2DoStep/"
                "fmi2Get* through ctypes) wrapped in perf_counter_ns accumulation; "
                "(loop wall time - time inside the FMU calls - the wrappers' own cost, "
                "calibrated on a trivial C call) / component steps; median of the "
                "repetitions"
            ),
            "component_steps": steps,
            "fmu_call_us_per_step": fmu_call_us,
            "cross_run_us_per_step": cross,
            "cross_run_method": (
                "median wall time of the uninstrumented FMU runs minus the median time "
                "inside the FMU calls of the instrumented runs, per component step "
                "(sensitive to load changes between runs)"
            ),
            "noop_slaves_us_per_step": noop_us,
            "noop_method": "the same master loop with no-op slaves of the same shape",
            "instrumentation_ns_per_call": instr_cost,
        },
    }


def _peers(
    summary: dict[str, dict[str, Any]],
    trajectories: dict[str, tuple[np.ndarray, np.ndarray] | None],
) -> dict[str, Any]:
    """Wall-time ratio (master FMU backend / engine) and pitch difference of each engine."""
    fmu = summary["master_fmu"]
    ref = trajectories.get("master_fmu")
    out: dict[str, Any] = {}
    for p in (*PEERS, "master_inprocess"):
        if p not in summary:
            if p in PEERS:
                out[p] = {"wall_ratio": None, "reason": "skipped (--no-peers)"}
            continue
        sp = summary[p]
        entry: dict[str, Any] = {
            "wall_s": sp.get("wall_s"),
            "wall_ratio": ratio_of(fmu.get("wall_s"), sp.get("wall_s")),
        }
        if sp.get("wall_s") is None:
            entry["reason"] = sp.get("error", "no successful run")
        if sp.get("setup_s") is not None and fmu.get("setup_s") is not None and sp.get("wall_s"):
            entry["wall_plus_setup_ratio"] = ratio_of(
                fmu["wall_s"] + fmu["setup_s"], sp["wall_s"] + sp["setup_s"]
            )
        tr = trajectories.get(p)
        if ref is not None and tr is not None:
            entry["max_pitch_diff_deg"] = max_pitch_diff_deg(ref, tr)
            entry["max_pitch_diff_deg_before_1s"] = max_pitch_diff_deg(ref, tr, 1.0)
        else:
            entry["max_pitch_diff_deg"] = None
        out[p] = entry
    return out


def bench_cosim(
    archive: Path, stop: float, reps: int, peers: bool, profile: bool, work: Path, out: Path
) -> dict[str, Any]:
    """Interleaved repetitions of every engine; medians, overhead, peer ratios and diffs.

    Parameters
    ----------
    archive : Path
        The ``.ssp`` every engine runs.
    stop : float
        Stop time, s.
    reps : int
        Repetitions of each engine.
    peers : bool
        Also run libcosim and ``fmpy.ssp``.
    profile : bool
        Also run the FMU backend under cProfile into ``out/profile_fmu.txt``.
    work : Path
        Folder for the workers' files.
    out : Path
        Output folder (for the profile).
    """
    engines = [e for e in COSIM_ENGINES if peers or e not in PEERS]
    runs: dict[str, list[dict[str, Any]]] = {e: [] for e in engines}
    trajectories: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
    for rep in range(reps):
        for e in engines:
            prefix = work / f"{e}_{rep}"
            res = run_worker(e, archive, stop, prefix)
            runs[e].append(res)
            if rep == 0:
                trajectories[e] = load_trajectory(prefix)
            wall = res.get("wall_s")
            shown = f"{wall:.3f} s" if isinstance(wall, float) else res.get("error", "?")
            print(f"  rep {rep + 1}/{reps} {e:18s} {shown}", file=sys.stderr, flush=True)
    profile_top = None
    if profile:
        prefix = work / "profile_fmu"
        res = run_worker("profile_fmu", archive, stop, prefix)
        prof = prefix.with_suffix(".prof.txt")
        if prof.is_file():
            (out / "profile_fmu.txt").write_text(prof.read_text())
            profile_top = {"file": "profile_fmu.txt", "wall_s_under_profiler": res.get("wall_s")}
        else:
            profile_top = {"error": res.get("error", "no profile written")}

    summary = {e: summarize_engine(runs[e], stop) for e in engines}
    peer_out = _peers(summary, trajectories)
    return {
        "engines": summary,
        "peers": peer_out,
        "rtf_fmu": summary["master_fmu"].get("rtf"),
        "rtf_inprocess": summary["master_inprocess"].get("rtf"),
        "rtf_note": (
            "rtf_* = stop time / median loop wall time; engines.*.rtf_best uses the fastest "
            "repetition and engines.*.rtf_cpu the process CPU time (less sensitive to other "
            "load on the machine)"
        ),
        **_overhead(runs, summary),
        "libcosim_wall_ratio": peer_out.get("libcosim", {}).get("wall_ratio"),
        "fmpy_ssp_wall_ratio": peer_out.get("fmpy_ssp", {}).get("wall_ratio"),
        "profile": profile_top,
    }
