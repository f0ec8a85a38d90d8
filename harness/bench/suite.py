"""``capsule-cosim bench``: MPC step time, co-simulation speed and master overhead, with peers.

Measured in one run on one machine, written to ``bench.json`` and ``bench.md``:

* **MPC step** (:meth:`components.controllers.MpcController.compute`: linearise,
  update, solve) over the in-process closed loop
  (:func:`components.closed_loop.run_closed_loop`) of the benchmarked scenario's case,
  for N_p in {10, 20, 30}: median, p99 and max over every step of every repetition,
  with the split into linearisation (``discretize_affine``), ``OSQP.update`` and
  ``OSQP.solve``. Parameter values come from ``components/parameters.py`` at run time.
* **Co-simulation** of a paper scenario (default ``mpc_ekf_cam1_0to30`` for 30 s: all
  six components, the EKF and the MPC): wall time of the simulation loop and real-time
  factor for this master's FMU and in-process backends.
* **Master overhead per component step**: the FMU run's wall time minus the time
  spent inside the FMU calls (``fmi2SetReal/SetInteger/DoStep/GetReal/GetInteger``,
  measured in a separate run with each raw ctypes call wrapped in ``perf_counter_ns``
  accumulation, less the timer's own cost), divided by the component steps taken.
  Cross-check: the same master with no-op slaves of the same shape.
* **Peers on the same .ssp**: libcosim via libcosimpy (its own SSP loader, which reads
  the OSP ``StepSizeHint`` of each component) and ``fmpy.ssp.simulate_ssp``; wall-time
  ratios (this master's FMU backend / the peer: below 1 means this master is faster)
  and the largest pitch difference from this master.

Every co-simulation run is a fresh interpreter (:mod:`capsule_cosim.harness.bench.engines`); the
engines are interleaved repetition by repetition so a change of machine load hits
them alike. Wall times are medians of the repetitions (5 by default, 1 with
``--quick``, which also shortens the stop time to 10 s so that it fits in well
under two minutes on two cores).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as _dt
import hashlib
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.resolve import resolve
from capsule_cosim.harness.workspace import SOURCE_ROOT

HORIZONS = (10, 20, 30)
DEFAULT_SCENARIO = "mpc_ekf_cam1_0to30"
FULL_STOP_S = 30.0
QUICK_STOP_S = 10.0
FULL_REPS = 5
COSIM_ENGINES = (
    "master_fmu",
    "master_fmu_timed",
    "master_inprocess",
    "master_noop",
    "libcosim",
    "fmpy_ssp",
)
PEERS = ("libcosim", "fmpy_ssp")
WORKER_TIMEOUT_S = 900.0
GOALS = (
    # key, description, quantity, comparison, target, horizon target
    ("mpc_median", "MPC step median, N_p = 20 (ms)", "mpc_median_ms", "<=", 0.5, 0.1),
    ("mpc_p99", "MPC step p99, N_p = 20 (ms)", "mpc_p99_ms", "<=", 2.0, None),
    ("rtf_fmu", "FMU backend real-time factor", "rtf_fmu", ">=", 10.0, 30.0),
    ("overhead", "master overhead per component step (us)", "overhead_us_per_step", "<=", None, 2),
    ("libcosim", "wall time / libcosim's", "libcosim_wall_ratio", "<", 1.0, 0.5),
)
"""Goals of issue 8: (key, description, bench.json quantity, comparison, goal, heading)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim bench``."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"1 repetition and a {QUICK_STOP_S:g} s stop time (a smoke run, not figures)",
    )
    parser.add_argument("--out", type=Path, default=Path("bench"), help="output folder")
    parser.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help=f"scenario name or .ssp path (default {DEFAULT_SCENARIO})",
    )
    parser.add_argument("--reps", type=int, default=None, help="repetitions (default 5; 1 quick)")
    parser.add_argument(
        "--stop-time", type=float, default=None, help="co-simulation stop time, s (default 30)"
    )
    parser.add_argument("--no-peers", action="store_true", help="skip libcosim and fmpy.ssp")
    parser.add_argument(
        "--profile",
        action="store_true",
        help="also profile the FMU-backend run (cProfile) into OUT/profile_fmu.txt",
    )


# --- machine ------------------------------------------------------------------------
def machine_info() -> dict[str, Any]:
    """CPU model, cores, load, Python and package versions."""
    from importlib import metadata

    model: str | None = None
    physical: set[tuple[str, str]] = set()
    with contextlib.suppress(OSError):
        phys_id = core_id = ""
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key, value = key.strip(), value.strip()
            if key == "model name" and model is None:
                model = value
            elif key == "physical id":
                phys_id = value
            elif key == "core id":
                core_id = value
                physical.add((phys_id, core_id))
    versions: dict[str, str | None] = {}
    for pkg in ("fmpy", "libcosimpy", "osqp", "numpy", "scipy", "pythonfmu"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    return {
        "cpu_model": model or platform.processor() or None,
        "logical_cores": os.cpu_count(),
        "physical_cores": len(physical) or None,
        "usable_cores": affinity,
        "load_average_start": _loadavg(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": versions,
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
    }


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


# --- MPC step -------------------------------------------------------------------------
@dataclasses.dataclass
class MpcSamples:
    """Per-step times of the MPC, ns, and OSQP iterations."""

    total: list[int] = dataclasses.field(default_factory=list)
    cpu: list[int] = dataclasses.field(default_factory=list)
    """Thread CPU time of each step, ns (excludes time the OS gave to other processes)."""
    linearize: list[int] = dataclasses.field(default_factory=list)
    update: list[int] = dataclasses.field(default_factory=list)
    solve: list[int] = dataclasses.field(default_factory=list)
    iterations: list[int] = dataclasses.field(default_factory=list)
    statuses: dict[str, int] = dataclasses.field(default_factory=dict)


@contextlib.contextmanager
def instrument_mpc() -> Iterator[MpcSamples]:
    """Time every :meth:`MpcController.compute` (and its linearisation, update, solve).

    Patches :class:`components.controllers.MpcController` and the module's
    ``discretize_affine`` for the duration of the ``with`` block, then restores them.
    """
    from capsule_cosim.components import controllers as ctl

    samples = MpcSamples()
    pc = time.perf_counter_ns
    tc = time.thread_time_ns
    orig_compute = ctl.MpcController.compute
    orig_disc = ctl.discretize_affine

    def disc(*args: Any, **kwargs: Any) -> Any:
        t0 = pc()
        r = orig_disc(*args, **kwargs)
        samples.linearize[-1] += pc() - t0
        return r

    def wrap_solver(solver: Any) -> None:
        upd, sol = solver.update, solver.solve

        def update(**kwargs: Any) -> Any:
            t0 = pc()
            r = upd(**kwargs)
            samples.update[-1] += pc() - t0
            return r

        def solve(*args: Any, **kwargs: Any) -> Any:
            t0 = pc()
            r = sol(*args, **kwargs)
            samples.solve[-1] += pc() - t0
            samples.iterations.append(int(getattr(r.info, "iter", -1)))
            status = str(r.info.status)
            samples.statuses[status] = samples.statuses.get(status, 0) + 1
            return r

        solver.update, solver.solve = update, solve
        solver._bench_wrapped = True

    def compute(self: Any, t: float) -> float:
        if not getattr(self.solver, "_bench_wrapped", False):
            wrap_solver(self.solver)
        samples.linearize.append(0)
        samples.update.append(0)
        samples.solve.append(0)
        c0 = tc()
        t0 = pc()
        r = orig_compute(self, t)
        samples.total.append(pc() - t0)
        samples.cpu.append(tc() - c0)
        return r

    ctl.MpcController.compute = compute  # type: ignore[method-assign]
    ctl.discretize_affine = disc  # type: ignore[assignment]
    try:
        yield samples
    finally:
        ctl.MpcController.compute = orig_compute  # type: ignore[method-assign]
        ctl.discretize_affine = orig_disc


def _stats_ms(ns: Sequence[int]) -> dict[str, float | None]:
    if not ns:
        return {"median": None, "p99": None, "max": None}
    a = np.asarray(ns, dtype=float) * 1e-6
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def bench_mpc(case: tuple[str, str], stop: float, reps: int) -> dict[str, Any]:
    """MPC step statistics per horizon over ``reps`` closed-loop runs of ``stop`` s.

    Parameters
    ----------
    case : (str, str)
        (strategy, maneuver) of :func:`components.closed_loop.paper_config`; an MPC
        strategy.
    stop : float
        Closed-loop run length, s.
    reps : int
        Runs per horizon.

    Returns
    -------
    dict
        ``{str(N_p): {median, p99, max, n, ...}}`` (ms).
    """
    from capsule_cosim.components.closed_loop import paper_config, run_closed_loop
    from capsule_cosim.components.parameters import MpcParams

    out: dict[str, Any] = {}
    for n_p in HORIZONS:
        cfg = paper_config(*case)
        if not isinstance(cfg.controller, MpcParams):
            raise UserError(f"scenario case {case}: not an MPC controller")
        cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, N_p=n_p))
        per_rep_median = []
        with instrument_mpc() as s:
            for _ in range(reps):
                k0 = len(s.total)
                run_closed_loop(cfg, stop_time=stop)
                per_rep_median.append(float(np.median(s.total[k0:])) * 1e-6 if s.total else None)
        entry: dict[str, Any] = dict(_stats_ms(s.total))
        entry.update(
            n=len(s.total),
            reps=reps,
            rate_hz=cfg.controller.rate_hz,
            median_per_rep=per_rep_median,
            cpu_time=_stats_ms(s.cpu),
            linearize=_stats_ms(s.linearize),
            update=_stats_ms(s.update),
            solve=_stats_ms(s.solve),
            osqp_iterations={
                "median": float(np.median(s.iterations)) if s.iterations else None,
                "max": int(max(s.iterations)) if s.iterations else None,
            },
            osqp_status=dict(s.statuses),
        )
        out[str(n_p)] = entry
    return out


# --- co-simulation runs ----------------------------------------------------------------
def resolve_archive(scenario: str) -> Path:
    """The ``.ssp`` archive of a scenario name or path (built or packed if missing or stale)."""
    archive = resolve(scenario, "fmu", log=print)
    if archive.is_dir():
        raise UserError(f"file {scenario}: bench needs a .ssp archive, not a folder")
    return archive.resolve()


def run_worker(engine: str, archive: Path, stop: float, prefix: Path) -> dict[str, Any]:
    """One engine run in a fresh interpreter; its results, or ``{'error': ...}``."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "capsule_cosim.harness.bench.engines",
        engine,
        str(archive),
        repr(stop),
    ]
    cmd.append(str(prefix))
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


def _load_traj(prefix: Path) -> tuple[np.ndarray, np.ndarray] | None:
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


def _median(xs: Sequence[float]) -> float | None:
    return float(statistics.median(xs)) if xs else None


def summarize_engine(runs: Sequence[dict[str, Any]], stop: float) -> dict[str, Any]:
    """Median wall and set-up times of an engine's repetitions."""
    ok = [r for r in runs if "error" not in r]
    errors = [r["error"] for r in runs if "error" in r]
    if not ok:
        return {"wall_s": None, "error": errors[0] if errors else "not run"}
    walls = [float(r["wall_s"]) for r in ok]
    wall = _median(walls)
    out: dict[str, Any] = {
        "wall_s": wall,
        "wall_s_runs": walls,
        "setup_s": _median([float(r.get("setup_s", 0.0)) for r in ok]),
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
            out[key] = _median(vals)
            out[f"{key}_runs"] = vals
    if out.get("cpu_s"):
        out["rtf_cpu"] = stop / out["cpu_s"]
    for key in (
        "fmu_calls",
        "timer_ns",
        "component_steps",
        "component_step_s",
        "base_step_s",
        "step_size_hints_s",
        "observed_controller_step_s",
        "loaded_by",
        "note",
        "step_s",
        "exit_status",
    ):
        if key in ok[0] and key not in ("component_steps",):
            out[key] = ok[0][key]
    if "component_steps" in ok[0] and isinstance(ok[0]["component_steps"], dict):
        out["steps_per_component"] = ok[0]["component_steps"]
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def bench_cosim(
    archive: Path, stop: float, reps: int, peers: bool, profile: bool, work: Path, out: Path
) -> dict[str, Any]:
    """Interleaved repetitions of every engine; medians, overhead, peer ratios and diffs."""
    engines = [e for e in COSIM_ENGINES if peers or e not in PEERS]
    runs: dict[str, list[dict[str, Any]]] = {e: [] for e in engines}
    trajectories: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
    for rep in range(reps):
        for e in engines:
            prefix = work / f"{e}_{rep}"
            res = run_worker(e, archive, stop, prefix)
            runs[e].append(res)
            if rep == 0:
                trajectories[e] = _load_traj(prefix)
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
    fmu = summary["master_fmu"]
    steps = fmu.get("component_steps") or None
    overhead = overhead_cross = fmu_call_us = instr_cost = None
    timed_runs = [r for r in runs["master_fmu_timed"] if "fmu_call_s" in r]
    if timed_runs and steps:
        # Same run: its wall time less the time inside the FMU calls and less the
        # wrappers' own cost outside their intervals (calibrated on a trivial C call).
        overhead = _median(
            [
                (r["wall_s"] - r["fmu_call_s"] - r.get("wrapper_s", 0.0)) / steps * 1e6
                for r in timed_runs
            ]
        )
        fmu_call_us = _median([r["fmu_call_s"] / steps * 1e6 for r in timed_runs])
        instr_cost = _median(
            [
                r["wrapper_outside_ns"] + r["timer_ns"]
                for r in timed_runs
                if "wrapper_outside_ns" in r
            ]
        )
        if fmu.get("wall_s"):
            overhead_cross = (
                (fmu["wall_s"] - _median([r["fmu_call_s"] for r in timed_runs])) / steps * 1e6
            )
    noop = summary["master_noop"]
    noop_us = noop["wall_s"] / steps * 1e6 if noop.get("wall_s") and steps else None

    ref = trajectories.get("master_fmu")
    peer_out: dict[str, Any] = {}
    for p in (*PEERS, "master_inprocess"):
        if p not in summary:
            if p in PEERS:
                peer_out[p] = {"wall_ratio": None, "reason": "skipped (--no-peers)"}
            continue
        sp = summary[p]
        entry: dict[str, Any] = {
            "wall_s": sp.get("wall_s"),
            "wall_ratio": _ratio(fmu.get("wall_s"), sp.get("wall_s")),
        }
        if sp.get("wall_s") is None:
            entry["reason"] = sp.get("error", "no successful run")
        if sp.get("setup_s") is not None and fmu.get("setup_s") is not None and sp.get("wall_s"):
            entry["wall_plus_setup_ratio"] = _ratio(
                fmu["wall_s"] + fmu["setup_s"], sp["wall_s"] + sp["setup_s"]
            )
        tr = trajectories.get(p)
        if ref is not None and tr is not None:
            entry["max_pitch_diff_deg"] = max_pitch_diff_deg(ref, tr)
            entry["max_pitch_diff_deg_before_1s"] = max_pitch_diff_deg(ref, tr, 1.0)
        else:
            entry["max_pitch_diff_deg"] = None
        peer_out[p] = entry
    return {
        "engines": summary,
        "peers": peer_out,
        "rtf_fmu": fmu.get("rtf"),
        "rtf_inprocess": summary["master_inprocess"].get("rtf"),
        "rtf_note": (
            "rtf_* = stop time / median loop wall time; engines.*.rtf_best uses the fastest "
            "repetition and engines.*.rtf_cpu the process CPU time (less sensitive to other "
            "load on the machine)"
        ),
        "overhead_us_per_step": overhead,
        "overhead": {
            "method": (
                "instrumented FMU-backend run: every raw FMU call (fmi2SetReal/SetInteger/"
                "DoStep/GetReal/GetInteger through ctypes) wrapped in perf_counter_ns "
                "accumulation; (loop wall time - time inside the FMU calls - the wrappers' "
                "own cost, calibrated on a trivial C call) / component steps; median of "
                "the repetitions"
            ),
            "component_steps": steps,
            "fmu_call_us_per_step": fmu_call_us,
            "cross_run_us_per_step": overhead_cross,
            "cross_run_method": (
                "median wall time of the uninstrumented FMU runs minus the median time "
                "inside the FMU calls of the instrumented runs, per component step "
                "(sensitive to load changes between runs)"
            ),
            "noop_slaves_us_per_step": noop_us,
            "noop_method": "the same master loop with no-op slaves of the same shape",
            "instrumentation_ns_per_call": instr_cost,
        },
        "libcosim_wall_ratio": peer_out.get("libcosim", {}).get("wall_ratio"),
        "fmpy_ssp_wall_ratio": peer_out.get("fmpy_ssp", {}).get("wall_ratio"),
        "profile": profile_top,
    }


# --- goals and report --------------------------------------------------------------------
def evaluate_goals(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Each goal of issue 8 with the measured value and whether it is met."""
    mpc20 = result["mpc_step_ms"].get("20", {})
    values = {
        "mpc_median_ms": mpc20.get("median"),
        "mpc_p99_ms": mpc20.get("p99"),
        "rtf_fmu": result.get("rtf_fmu"),
        "overhead_us_per_step": result.get("overhead_us_per_step"),
        "libcosim_wall_ratio": result.get("libcosim_wall_ratio"),
    }

    def met(v: float | None, op: str, target: float | None) -> bool | None:
        if v is None or target is None:
            return None
        return {"<=": v <= target, ">=": v >= target, "<": v < target}[op]

    out = []
    for key, desc, quantity, op, goal, heading in GOALS:
        v = values[quantity]
        out.append(
            {
                "goal": key,
                "description": desc,
                "quantity": quantity,
                "measured": v,
                "comparison": op,
                "target": goal,
                "met": met(v, op, goal),
                "headed_for": heading,
                "headed_for_met": met(v, op, heading),
            }
        )
    return out


def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, float)):
        if not math.isfinite(float(x)):
            return str(x)
        return f"{x:.{nd}f}"
    return str(x)


def markdown(result: dict[str, Any]) -> str:
    """The Markdown tables of ``bench.md``."""
    m = result["machine"]
    sc = result["scenario"]
    lines = [
        "# capsule-cosim bench",
        "",
        f"Machine: {m['cpu_model']}, {m['logical_cores']} logical cores "
        f"({m['physical_cores']} physical), load average at start {m['load_average_start']}; "
        f"Python {m['python']}, FMPy {m['packages'].get('fmpy')}, "
        f"libcosimpy {m['packages'].get('libcosimpy')}, OSQP {m['packages'].get('osqp')}. "
        f"{result['reps']} repetition(s){' (--quick)' if result['quick'] else ''}; "
        f"{result['created']}.",
        "",
        f"## MPC step (linearise + update + solve), closed loop {result['mpc_case']} "
        f"for {_f(result['mpc_stop_time_s'], 0)} s",
        "",
        "| N_p | steps | median ms | p99 ms | max ms | CPU-time p99 / max ms "
        "| linearise median | update median | solve median | OSQP iter median / max |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n_p, e in result["mpc_step_ms"].items():
        it = e["osqp_iterations"]
        lines.append(
            f"| {n_p} | {e['n']} | {_f(e['median'])} | {_f(e['p99'])} | {_f(e['max'])} "
            f"| {_f(e.get('cpu_time', {}).get('p99'))} / {_f(e.get('cpu_time', {}).get('max'))} "
            f"| {_f(e['linearize']['median'])} | {_f(e['update']['median'])} "
            f"| {_f(e['solve']['median'])} | {_f(it['median'], 0)} / {it['max']} |"
        )
    lines += [
        "",
        f"## Co-simulation: {sc['name']}, {_f(sc['stop_time_s'], 0)} s simulated",
        "",
        "Wall time of the simulation loop (set-up separate), median of the repetitions; "
        "ratio = this master's FMU-backend wall time / the engine's (below 1: this "
        "master is faster); pitch difference = largest |theta - theta_master_fmu|.",
        "",
        "| engine | wall s | real-time factor | best / CPU-time RTF | set-up s "
        "| component steps | wall ratio | max pitch diff deg | diff before 1 s deg |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    labels = {
        "master_fmu": "this master, FMU backend",
        "master_inprocess": "this master, in-process backend",
        "master_noop": "this master, no-op slaves",
        "master_fmu_timed": "this master, FMU calls timed",
        "libcosim": "libcosim (libcosimpy)",
        "fmpy_ssp": "fmpy.ssp.simulate_ssp",
    }
    peers = result["peers"]
    for e, s in result["engines"].items():
        p = peers.get(e, {})
        wall = s.get("wall_s")
        shown = _f(wall) if wall is not None else f"n/a ({s.get('error')})"
        lines.append(
            f"| {labels.get(e, e)} | {shown} | {_f(s.get('rtf'), 1)} "
            f"| {_f(s.get('rtf_best'), 1)} / {_f(s.get('rtf_cpu'), 1)} | {_f(s.get('setup_s'), 2)} "
            f"| {s.get('component_steps') or 'n/a'} | {_f(p.get('wall_ratio'), 2) if p else ''} "
            f"| {_f(p.get('max_pitch_diff_deg'), 2) if p else ''} "
            f"| {_f(p.get('max_pitch_diff_deg_before_1s'), 3) if p else ''} |"
        )
    ov = result["overhead"]
    lines += [
        "",
        f"Master overhead: **{_f(result['overhead_us_per_step'], 2)} us per component step** "
        f"(FMU calls {_f(ov['fmu_call_us_per_step'], 2)} us per step; no-op slaves "
        f"{_f(ov['noop_slaves_us_per_step'], 2)} us per step). Method: {ov['method']}.",
        "",
        "## Goals (issue 8)",
        "",
        "| quantity | measured | goal | met | headed for | met |",
        "|---|---|---|---|---|---|",
    ]
    for g in result["goals"]:
        lines.append(
            f"| {g['description']} | {_f(g['measured'], 3)} "
            f"| {g['comparison']} {_f(g['target'], 1) if g['target'] is not None else '-'} "
            f"| {_f(g['met'])} "
            f"| {g['comparison']} {_f(g['headed_for'], 1) if g['headed_for'] is not None else '-'}"
            f" | {_f(g['headed_for_met'])} |"
        )
    if result["quick"]:
        lines += ["", f"(--quick: {result['quick_note']})"]
    return "\n".join(lines) + "\n"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def main(args: argparse.Namespace) -> int:
    """Run the benchmark, write ``bench.json`` and ``bench.md`` into ``--out``."""
    from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, parse_name
    from capsule_cosim.harness.ssp import load_scenario

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    reps = args.reps if args.reps is not None else (1 if args.quick else FULL_REPS)
    if reps < 1:
        raise UserError(f"--reps {reps}: must be at least 1")
    stop = (
        args.stop_time
        if args.stop_time is not None
        else (QUICK_STOP_S if args.quick else FULL_STOP_S)
    )
    if not stop > 0:
        raise UserError(f"--stop-time {stop}: must be positive")
    archive = resolve_archive(args.scenario)
    loaded = load_scenario(archive, backend="fmu")
    try:
        s = loaded.scenario
        scenario = {
            "name": s.name,
            "archive": str(archive),
            "archive_sha256": _sha256(archive),
            "stop_time_s": stop,
            "ssd_stop_time_s": float(s.stop_time),
            "component_step_s": {c.name: float(c.step) for c in s.components},
        }
    finally:
        loaded.cleanup()
    name = s.name if s.name in SCENARIO_NAMES else DEFAULT_SCENARIO
    case = parse_name(name)
    if not case[0].startswith("mpc"):
        case = parse_name(DEFAULT_SCENARIO)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    result: dict[str, Any] = {
        "schema": 1,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "quick": bool(args.quick),
        "quick_note": (
            f"1 repetition and a {stop:g} s stop time instead of {FULL_REPS} and "
            f"{FULL_STOP_S:g} s: a smoke run, not the reported figures"
            if args.quick
            else None
        ),
        "reps": reps,
        "machine": machine_info(),
        "scenario": scenario,
    }
    print(f"bench: MPC step, N_p in {HORIZONS}, {reps} x {stop:g} s", file=sys.stderr)
    result["mpc_case"] = f"{case[0]}_{case[1]}"
    result["mpc_stop_time_s"] = stop
    result["mpc_step_ms"] = bench_mpc(case, stop, reps)
    from capsule_cosim.components.closed_loop import paper_config

    result["mpc_params"] = {
        k: v
        for k, v in dataclasses.asdict(paper_config(*case).controller).items()
        if isinstance(v, (int, float, str))
    }
    print(f"bench: co-simulation of {s.name}, {reps} x {stop:g} s", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        # Every engine and repetition runs this one copy, even if the archive is rebuilt
        # meanwhile (its sha256 is recorded above).
        frozen = Path(tmp) / archive.name
        shutil.copyfile(archive, frozen)
        if _sha256(frozen) != scenario["archive_sha256"]:
            raise UserError(f"file {archive}: changed while the benchmark started; run again")
        result.update(
            bench_cosim(frozen, stop, reps, not args.no_peers, args.profile, Path(tmp), out)
        )
    result["machine"]["load_average_end"] = _loadavg()
    result["bench_wall_s"] = time.perf_counter() - t_start
    result["goals"] = evaluate_goals(result)
    (out / "bench.json").write_text(json.dumps(result, indent=2, default=_json_default) + "\n")
    (out / "bench.md").write_text(markdown(result))
    print(markdown(result))
    return 0


def _json_default(x: object) -> object:
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return str(x)
