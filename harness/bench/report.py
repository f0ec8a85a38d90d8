"""The benchmark's goals and its Markdown report (``bench.md``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from capsule_cosim.harness.bench.sweep_scaling import OVERHEAD_GOAL, SPEEDUP_GOAL

GOALS = (
    # key, description, quantity, comparison, target, heading
    (
        "mpc_median",
        "MPC step median, N_p = 20, thread CPU time (ms)",
        "mpc_median_ms",
        "<=",
        0.1,
        None,
    ),
    ("mpc_p99", "MPC step p99, N_p = 20, thread CPU time (ms)", "mpc_p99_ms", "<=", 0.3, None),
    ("rtf_fmu", "FMU backend real-time factor", "rtf_fmu", ">=", 30.0, None),
    (
        "overhead",
        "master overhead per component step (us)",
        "overhead_us_per_step",
        "<=",
        2.0,
        None,
    ),
    ("libcosim", "wall time / libcosim's", "libcosim_wall_ratio", "<", 1.0, 0.5),
    (
        "native_rtf",
        "native physics FMU backend real-time factor",
        "rtf_native_fmu",
        ">=",
        60.0,
        None,
    ),
    (
        "native_plant",
        "native plant step (fmi2DoStep, 1 ms, in a C host), Python / native cost",
        "native_plant_step_ratio",
        ">=",
        20.0,
        None,
    ),
    (
        "sweep_speedup",
        "Dask sweep throughput, 2 workers / 1 worker",
        "sweep_speedup",
        ">=",
        SPEEDUP_GOAL,
        None,
    ),
    (
        "sweep_overhead",
        "Dask task's extra wall time over a direct run (fraction)",
        "sweep_overhead_per_task",
        "<=",
        OVERHEAD_GOAL,
        None,
    ),
)
"""(key, description, measured quantity, comparison, goal, the value headed for)."""

ENGINE_LABELS = {
    "master_fmu": "this master, FMU backend",
    "master_inprocess": "this master, in-process backend",
    "master_noop": "this master, no-op slaves",
    "master_fmu_timed": "this master, FMU calls timed",
    "libcosim": "libcosim (libcosimpy)",
    "fmpy_ssp": "fmpy.ssp.simulate_ssp",
}


def _met(v: float | None, op: str, target: float | None) -> bool | None:
    if v is None or target is None:
        return None
    return {"<=": v <= target, ">=": v >= target, "<": v < target}[op]


def evaluate_goals(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Each goal with the measured value and whether it is met (None: not measured).

    Parameters
    ----------
    result : dict
        The benchmark result (``bench.json``) with ``mpc_step_ms``, ``rtf_fmu``,
        ``overhead_us_per_step``, ``libcosim_wall_ratio`` and, if measured, ``native``
        and ``sweep_scaling_2_workers``.
    """
    mpc20 = result["mpc_step_ms"].get("20", {})
    native = result.get("native") or {}
    sweep = result.get("sweep_scaling_2_workers") or {}
    values = {
        "mpc_median_ms": mpc20.get("cpu_time", {}).get("median"),
        "mpc_p99_ms": mpc20.get("cpu_time", {}).get("p99"),
        "rtf_fmu": result.get("rtf_fmu"),
        "overhead_us_per_step": result.get("overhead_us_per_step"),
        "libcosim_wall_ratio": result.get("libcosim_wall_ratio"),
        "rtf_native_fmu": native.get("rtf_native_fmu"),
        "native_plant_step_ratio": native.get("plant_step_ratio"),
        "sweep_speedup": sweep.get("speedup_2_over_1"),
        "sweep_overhead_per_task": sweep.get("overhead_per_task"),
    }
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
                "met": _met(v, op, goal),
                "headed_for": heading,
                "headed_for_met": _met(v, op, heading),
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


def _s(seconds: float) -> str:
    """A time in seconds as given (``2.5``, ``30``), not rounded to whole seconds."""
    return f"{seconds:g}"


def _mpc_lines(result: dict[str, Any]) -> list[str]:
    lines = [
        f"## MPC step (prepare + update + solve), closed loop {result['mpc_case']} "
        f"for {_s(result['mpc_stop_time_s'])} s",
        "",
        "prepare = linearise, discretise and fill the QP, and on an exactly solved step "
        "the KKT or DAQP solve (the step less the OSQP calls); exact = share of the steps "
        "solved without OSQP (with an active bound: by DAQP); OSQP steps = the others.",
        "",
        "| N_p | steps | median ms | p99 ms | max ms | CPU-time median / p99 / max ms "
        "| prepare median | update median | solve median | OSQP iter median / max "
        "| exact (active bound) | OSQP steps median / p99 ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n_p, e in result["mpc_step_ms"].items():
        it = e["osqp_iterations"]
        cpu = e.get("cpu_time", {})
        osqp_steps = e.get("osqp_steps", {})
        exact, active = e.get("exact_share"), e.get("active_set_share")
        share = "" if exact is None else f"{100 * exact:.0f} %"
        if exact is not None and active is not None:
            share += f" ({100 * active:.0f} %)"
        lines.append(
            f"| {n_p} | {e['n']} | {_f(e['median'])} | {_f(e['p99'])} | {_f(e['max'])} "
            f"| {_f(cpu.get('median'))} / {_f(cpu.get('p99'))} / {_f(cpu.get('max'))} "
            f"| {_f(e['prepare']['median'])} | {_f(e['update']['median'])} "
            f"| {_f(e['solve']['median'])} | {_f(it['median'], 0)} / {_f(it['max'], 0)} "
            f"| {share} "
            f"| {_f(osqp_steps.get('median'))} / {_f(osqp_steps.get('p99'))} |"
        )
    return lines


def _cosim_lines(result: dict[str, Any]) -> list[str]:
    sc = result["scenario"]
    lines = [
        f"## Co-simulation: {sc['name']}, {_s(sc['stop_time_s'])} s simulated",
        "",
        "Wall time of the simulation loop (set-up separate), median of the repetitions; "
        "ratio = this master's FMU-backend wall time / the engine's (below 1: this "
        "master is faster); pitch difference = largest |theta - theta_master_fmu|.",
        "",
        "| engine | wall s | real-time factor | best / CPU-time RTF | set-up s "
        "| component steps | wall ratio | max pitch diff deg | diff before 1 s deg |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    peers = result["peers"]
    for e, s in result["engines"].items():
        p = peers.get(e, {})
        wall = s.get("wall_s")
        shown = _f(wall) if wall is not None else f"n/a ({s.get('error')})"
        lines.append(
            f"| {ENGINE_LABELS.get(e, e)} | {shown} | {_f(s.get('rtf'), 1)} "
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
    ]
    return lines


def _profile_lines(result: dict[str, Any]) -> list[str]:
    """Where the FMU backend's time goes: each slave's FMU calls, the master, the floors."""
    timed = result["engines"].get("master_fmu_timed", {})
    calls = timed.get("fmu_calls_by_slave")
    if not calls:
        return []
    stop = result["scenario"]["stop_time_s"]
    wall = timed.get("wall_s") or 0.0
    lines = [
        "## Profile of the FMU backend (the timed run)",
        "",
        f"Time inside each raw FMU call, per slave and call, over the {_s(stop)} s run; "
        "floors: an fmi2GetReal of no variable on the same FMU (the crossing into it) and "
        "a raw ctypes call of a trivial C function.",
        "",
        "| slave | call | calls | us per call | s in all | share of the loop |",
        "|---|---|---|---|---|---|",
    ]
    for key, e in sorted(calls.items(), key=lambda kv: -kv[1]["total_s"]):
        slave, _, call = key.partition(" ")
        share = e["total_s"] / wall if wall else None
        lines.append(
            f"| {slave} | {call} | {e['calls']} | {_f(e['us_per_call'], 2)} "
            f"| {_f(e['total_s'], 3)} | {'' if share is None else f'{100 * share:.1f} %'} |"
        )
    ov = result.get("overhead", {})
    steps = ov.get("component_steps") or 0
    over = result.get("overhead_us_per_step")
    if over is not None and steps and wall:
        lines.append(
            f"| master | loop outside the FMU calls | {steps} steps | {_f(over, 2)} "
            f"| {_f(over * steps * 1e-6, 3)} | {100 * over * steps * 1e-6 / wall:.1f} % |"
        )
    empty = timed.get("empty_fmu_call_us") or {}
    raw = timed.get("raw_ctypes_call_ns")
    noop = ov.get("noop_slaves_us_per_step")
    lines += [
        "",
        "Floors: empty FMU call "
        + ", ".join(f"{k} {_f(v, 2)} us" for k, v in empty.items())
        + f"; raw ctypes call {_f(raw, 0)} ns; the master loop with no-op slaves "
        f"{_f(noop, 2)} us per component step.",
    ]
    return lines


def _native_lines(native: dict[str, Any]) -> list[str]:
    """The native-physics tables (:mod:`capsule_cosim.harness.bench.native`)."""
    lines = ["## Native physics: C FMUs of the plant, drivers, IMU and camera", ""]
    if native.get("skipped"):
        return [*lines, f"Not measured: {native['skipped']}."]
    lines += [f"Step cost, {native['step_method']}.", ""]
    if native.get("step_error"):
        lines.append(f"Step cost not measured: {native['step_error']}.")
    else:
        lines += [
            "| slot | fmi2DoStep: Python FMU us | native FMU us | Python / native "
            "| with exchange: Python FMU us | native FMU us | Python / native |",
            "|---|---|---|---|---|---|---|",
        ]
        for slot, e in native["step_us"].items():
            lines.append(
                f"| {slot} ({e['python_model']} / {e['native_model']}) "
                f"| {_f(e.get('python_do_step_us'), 2)} | {_f(e.get('native_do_step_us'), 2)} "
                f"| {_f(e.get('do_step_ratio'), 1)} | {_f(e['python_us'], 2)} "
                f"| {_f(e['native_us'], 2)} | {_f(e['ratio'], 1)} |"
            )
        long = native["plant_long_step"]
        lines.append(
            f"| plant model alone: one {_s(long['step_s'])} s fmi2DoStep, per simulated ms "
            f"| {_f(long['python_us_per_ms'], 2)} | {_f(long['native_us_per_ms'], 2)} "
            f"| {_f(long['ratio'], 1)} | | | |"
        )
        host = native.get("c_host_do_step_us")
        if host:
            lines += [
                "",
                "fmi2DoStep (1 ms) timed in a C host (harness/bench/c/step_timer.c), no "
                "Python between host and FMU:",
                "",
                "| slot | Python FMU us | native FMU us | Python / native |",
                "|---|---|---|---|",
            ]
            for slot, e in host.items():
                lines.append(
                    f"| {slot} | {_f(e['python_us'], 2)} | {_f(e['native_us'], 3)} "
                    f"| {_f(e['ratio'], 1)} |"
                )
        elif native.get("c_host_error"):
            lines += ["", f"C host not measured: {native['c_host_error']}."]
    lines += [
        "",
        f"FMU backend, {_s(native['stop_time_s'])} s simulated, median of the repetitions:",
        "",
        "| scenario | wall s | real-time factor | best / CPU-time RTF |",
        "|---|---|---|---|",
    ]
    for engine, name in (
        ("python_fmu", native["python_scenario"]),
        ("native_fmu", native["scenario"]),
    ):
        s = native["engines"][engine]
        wall = _f(s.get("wall_s")) if s.get("wall_s") is not None else f"n/a ({s.get('error')})"
        lines.append(
            f"| {name} | {wall} | {_f(s.get('rtf'), 1)} "
            f"| {_f(s.get('rtf_best'), 1)} / {_f(s.get('rtf_cpu'), 1)} |"
        )
    lines += ["", f"Native / Python real-time factor: {_f(native['rtf_ratio'], 2)}."]
    return lines


def _sweep_lines(sweep: dict[str, Any]) -> list[str]:
    """The sweep-scaling section (:mod:`capsule_cosim.harness.bench.sweep_scaling`)."""
    lines = [
        f"## Sweep scaling on Dask: {sweep['cells']} cells of {sweep['scenario']}, "
        f"{_s(sweep['stop_time_s'])} s each",
        "",
        "The whole sweep through run_sweep on a local cluster (scenario shipped, tasks, "
        "results gathered and written); the cluster's start-up and the sweep's preparation "
        "apart.",
        "",
        "| workers | sweep s | cells per s | cluster start-up s | preparation s |",
        "|---|---|---|---|---|",
    ]
    for n in (1, 2):
        e = sweep[f"workers_{n}"]
        lines.append(
            f"| {n} | {_f(e['run_s'])} | {_f(e['cells_per_s'], 2)} "
            f"| {_f(e['cluster_start_s'], 2)} | {_f(e['prepare_s'], 2)} |"
        )
    lines += [
        "",
        f"Speedup 2 / 1 workers: **{_f(sweep['speedup_2_over_1'], 2)}**; a Dask task costs "
        f"{100 * sweep['overhead_per_task']:+.1f} % over a direct run (the median ratio of "
        f"the paired cells; medians {_f(sweep['direct_s_per_cell'])} s direct, "
        f"{_f(sweep['task_s_per_cell'])} s as a task); outside the cells "
        f"{_f(1e3 * sweep['outside_cell_s_per_task'], 1)} ms per "
        f"task; load average {sweep['load_average_start']} -> {sweep['load_average_end']}.",
    ]
    return lines


def _goal_lines(result: dict[str, Any]) -> list[str]:
    lines = [
        "## Goals",
        "",
        "| quantity | measured | goal | met | headed for | met |",
        "|---|---|---|---|---|---|",
    ]
    for g in result["goals"]:
        target = _f(g["target"], 1) if g["target"] is not None else "-"
        heading = _f(g["headed_for"], 1) if g["headed_for"] is not None else "-"
        lines.append(
            f"| {g['description']} | {_f(g['measured'], 3)} "
            f"| {g['comparison']} {target} | {_f(g['met'])} "
            f"| {g['comparison']} {heading} | {_f(g['headed_for_met'])} |"
        )
    return lines


def markdown(result: dict[str, Any]) -> str:
    """The Markdown tables of ``bench.md``: machine, MPC step, co-simulation, native, sweep
    scaling, goals."""
    m = result["machine"]
    profile = _profile_lines(result)
    profile = [*profile, ""] if profile else []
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
        *_mpc_lines(result),
        "",
        *_cosim_lines(result),
        "",
        *profile,
        *([*_native_lines(result["native"]), ""] if result.get("native") else []),
        *(
            [*_sweep_lines(result["sweep_scaling_2_workers"]), ""]
            if result.get("sweep_scaling_2_workers")
            else []
        ),
        *_goal_lines(result),
    ]
    if result["quick"]:
        lines += ["", f"(--quick: {result['quick_note']})"]
    return "\n".join(lines) + "\n"


def json_default(x: object) -> object:
    """``json.dumps`` fallback: numpy scalars as numbers (non-finite as null), else text."""
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return str(x)
