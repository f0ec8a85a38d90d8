"""``capsule-cosim bench``: the quick run finishes and writes the documented shape.

The test checks the shape of ``bench.json`` and ``bench.md``, not the times.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from capsule_cosim.components.closed_loop import build_blocks, paper_config, step_loop
from capsule_cosim.harness.bench.cosim import max_pitch_diff_deg, summarize_engine
from capsule_cosim.harness.bench.mpc import HORIZONS, MpcSamples, TimedMpc, run_timed_loop
from capsule_cosim.harness.bench.report import evaluate_goals, markdown
from capsule_cosim.harness.workspace import SOURCE_ROOT as REPO

TOP_KEYS = (
    "mpc_step_ms",
    "rtf_fmu",
    "rtf_inprocess",
    "overhead_us_per_step",
    "libcosim_wall_ratio",
    "fmpy_ssp_wall_ratio",
    "machine",
    "scenario",
    "engines",
    "peers",
    "native",
    "goals",
)


def _number_or_none(x: object) -> bool:
    return x is None or (isinstance(x, (int, float)) and math.isfinite(float(x)))


@pytest.mark.slow
@pytest.mark.long
def test_bench_quick_shape(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "capsule_cosim.harness.cli.main",
            "bench",
            "--quick",
            "--no-sweep",  # measured by tests/test_sweep_bench.py
            "--out",
            str(out),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((out / "bench.json").read_text())
    for key in TOP_KEYS:
        assert key in data, key
    assert data["quick"] is True and data["reps"] == 1
    assert data["scenario"]["stop_time_s"] > 0  # the shortened --quick stop time is recorded
    assert data["machine"]["cpu_model"] and data["machine"]["logical_cores"] >= 1
    for n_p in HORIZONS:
        entry = data["mpc_step_ms"][str(n_p)]
        for stat in ("median", "p99", "max"):
            assert isinstance(entry[stat], float) and entry[stat] > 0
        assert entry["median"] <= entry["p99"] <= entry["max"]
        assert isinstance(entry["prepare"]["median"], float) and entry["prepare"]["median"] > 0
        # Every step is solved without OSQP, those of the lift-off (the slew bound
        # active) by DAQP: no OSQP call is timed.
        assert entry["exact_share"] == 1.0 and 0.0 < entry["active_set_share"] < 0.5
        assert entry["update"]["max"] == entry["solve"]["max"] == 0.0
        assert entry["osqp_steps"]["max"] is None and entry["osqp_iterations"]["max"] is None
    for key in ("rtf_fmu", "rtf_inprocess", "overhead_us_per_step"):
        assert isinstance(data[key], float) and math.isfinite(data[key]), key
    for peer in ("libcosim", "fmpy_ssp"):
        ratio = data[f"{peer}_wall_ratio"]
        assert _number_or_none(ratio)
        if ratio is None:  # unavailable: null with the reason
            assert data["peers"][peer]["reason"]
        else:
            assert _number_or_none(data["peers"][peer]["max_pitch_diff_deg"])
    assert {g["goal"] for g in data["goals"]} >= {"mpc_median", "rtf_fmu", "libcosim"}
    timed = data["engines"]["master_fmu_timed"]
    profile = timed["fmu_calls_by_slave"]
    assert {k.split()[0] for k in profile} == set(timed["steps_per_component"])
    assert profile["plant fmi2DoStep"]["calls"] == timed["steps_per_component"]["plant"]
    assert sum(e["total_s"] for e in profile.values()) < timed["wall_s"]
    assert 0 < timed["raw_ctypes_call_ns"] < 1e5
    assert all(0 < v < 1e3 for v in timed["empty_fmu_call_us"].values())
    md = (out / "bench.md").read_text()
    assert "| N_p |" in md and "libcosim" in md and "fmpy.ssp" in md
    assert "## Profile of the FMU backend" in md and "| plant | fmi2DoStep |" in md


NO_COSIM: dict[str, Any] = {
    "engines": {},
    "peers": {},
    "rtf_fmu": None,
    "overhead_us_per_step": None,
    "overhead": {"fmu_call_us_per_step": None, "noop_slaves_us_per_step": None, "method": "m"},
    "libcosim_wall_ratio": None,
}
"""The co-simulation part of a result with no engine measured."""


def bench_result(
    stop_time_s: float, reps: int, osqp_iterations: dict[str, Any], **fields: Any
) -> dict[str, Any]:
    """A bench result as ``run_bench`` writes it, its figures unmeasured but ``fields``."""
    stats = {"median": 0.2, "p99": 0.5, "max": 1.0, "n": 3}
    empty = {"median": None}
    mpc = {
        str(n): {
            **stats,
            "prepare": empty,
            "update": empty,
            "solve": empty,
            "osqp_iterations": osqp_iterations,
        }
        for n in HORIZONS
    }
    return {
        "machine": {
            "cpu_model": "cpu",
            "logical_cores": 2,
            "physical_cores": 2,
            "load_average_start": None,
            "python": "3",
            "packages": {},
        },
        "scenario": {"name": "x", "stop_time_s": stop_time_s},
        "reps": reps,
        "quick": False,
        "quick_note": None,
        "created": "now",
        "mpc_case": "mpc_ekf_cam1_0to30",
        "mpc_stop_time_s": stop_time_s,
        "mpc_step_ms": mpc,
        **NO_COSIM,
        **fields,
    }


def test_max_pitch_diff() -> None:
    t = np.linspace(0.0, 2.0, 2001)
    ref = (t, np.zeros_like(t))
    other_t = t[:1500]
    other = (other_t, np.where(other_t > 1.0, np.radians(2.0), 0.0))
    assert max_pitch_diff_deg(ref, other) == pytest.approx(2.0)
    assert max_pitch_diff_deg(ref, other, t_max=1.0) == pytest.approx(0.0, abs=1e-12)


def test_unavailable_peer_is_null_with_reason() -> None:
    failed = summarize_engine([{"engine": "libcosim", "error": "ImportError: no libcosimpy"}], 30)
    assert failed["wall_s"] is None and "libcosimpy" in failed["error"]
    ok = summarize_engine(
        [
            {"engine": "master_fmu", "wall_s": 2.0, "setup_s": 0.5, "total_component_steps": 10},
            {"engine": "master_fmu", "wall_s": 4.0, "setup_s": 0.5, "total_component_steps": 10},
            {"engine": "master_fmu", "wall_s": 3.0, "setup_s": 0.5, "total_component_steps": 10},
        ],
        30.0,
    )
    assert ok["wall_s"] == 3.0 and ok["rtf"] == 10.0
    profiled = summarize_engine(
        [
            {"wall_s": w, "fmu_calls_by_slave": {"plant fmi2DoStep": {"total_s": w / 2}}}
            for w in (5.0, 2.0, 3.0)
        ],
        30.0,
    )  # the first run was the slowest: the profile is the median run's, 3.0 s
    assert profiled["fmu_calls_by_slave"]["plant fmi2DoStep"]["total_s"] == 1.5
    result = bench_result(
        stop_time_s=30.0,
        reps=5,
        osqp_iterations={"median": 25.0, "max": 40},
        engines={"master_fmu": ok, "libcosim": failed},
        peers={"libcosim": {"wall_ratio": None, "reason": failed["error"]}},
        rtf_fmu=10.0,
        rtf_inprocess=None,
        fmpy_ssp_wall_ratio=None,
    )
    result["goals"] = evaluate_goals(result)
    by_goal = {g["goal"]: g for g in result["goals"]}
    assert by_goal["libcosim"]["met"] is None and by_goal["rtf_fmu"]["met"] is False
    md = markdown(result)
    assert "n/a (ImportError: no libcosimpy)" in md


@pytest.mark.parametrize("exact_solve", [2, 0])
def test_timed_mpc_commands_equal_the_plain_controller(exact_solve: int) -> None:
    """The instrument times the controller without changing what it computes."""
    cfg = paper_config("mpc_ekf_cam1", "0to30")
    ctl = dataclasses.replace(cfg.controller, exact_solve=exact_solve)
    cfg = dataclasses.replace(cfg, controller=ctl)
    plain, timed = build_blocks(cfg), build_blocks(cfg)
    samples = MpcSamples()
    timed["controller"] = TimedMpc(cfg.controller, samples)
    for b in (plain, timed):
        b["controller"].u["theta_ref"] = cfg.theta_ref
    h = 1e-3
    commands: list[tuple[float, float]] = []
    for k in range(6000):  # past settling: held-model steps are solved exactly
        step_loop(plain, k * h, h)
        step_loop(timed, k * h, h)
        commands.append((plain["controller"].y["u1"], timed["controller"].y["u1"]))
    assert [a for a, _ in commands] == [b for _, b in commands]
    assert plain["plant"].y["theta"] == timed["plant"].y["theta"]
    n = timed["controller"].solves
    assert n > 0 and len(samples.total) == len(samples.update) == len(samples.solve) == n
    n_osqp = n - timed["controller"].exact_solves
    assert len(samples.iterations) == n_osqp and sum(samples.statuses.values()) == n_osqp
    assert samples.exact.count(True) == timed["controller"].exact_solves
    assert samples.active_set.count(True) == timed["controller"].active_set_solves
    # Exactly (with the lift-off's active slew bound by DAQP), or all by OSQP.
    assert n_osqp == (0 if exact_solve else n)
    assert (samples.active_set.count(True) > 0) == bool(exact_solve)
    for total, update, solve, exact in zip(
        samples.total, samples.update, samples.solve, samples.exact, strict=True
    ):
        # A step solved exactly calls no OSQP; the others call both update and solve.
        assert (update == 0 and solve == 0) if exact else (update > 0 and solve > 0)
        assert update + solve < total
    assert all(p > 0 for p in samples.prepare())


def test_timed_loop_rejects_a_non_mpc_controller() -> None:
    from capsule_cosim.harness.master import UserError

    with pytest.raises(UserError, match="not an MPC"):
        run_timed_loop(paper_config("onoff", "90to30"), 0.1, MpcSamples())


def test_the_sweep_scaling_is_reported_with_its_goals() -> None:
    # docs/benchmarks.md: the bench measures the Dask sweep's scaling and writes it to
    # bench.json and bench.md, with its goals (2 workers >= 1.8x one, <= 10 % per task).
    workers = {"run_s": 8.0, "cells_per_s": 2.0, "cluster_start_s": 0.5, "prepare_s": 1.0}
    result = bench_result(
        stop_time_s=10.0,
        reps=1,
        osqp_iterations={"median": None, "max": None},
        sweep_scaling_2_workers={
            "scenario": "mpc_ekf_cam1_0to30",
            "cells": 16,
            "stop_time_s": 1.0,
            "direct_s_per_cell": 0.5,
            "task_s_per_cell": 0.51,
            "workers_1": workers,
            "workers_2": {**workers, "run_s": 4.2, "cells_per_s": 3.81},
            "speedup_2_over_1": 1.9047,
            "overhead_per_task": 0.125,
            "outside_cell_s_per_task": 0.004,
            "load_average_start": [1.0, 1.0, 1.0],
            "load_average_end": [1.5, 1.0, 1.0],
        },
    )
    result["goals"] = evaluate_goals(result)
    by_goal = {g["goal"]: g for g in result["goals"]}
    assert by_goal["sweep_speedup"]["measured"] == 1.9047 and by_goal["sweep_speedup"]["met"]
    assert by_goal["sweep_overhead"]["met"] is False  # 12.5 % > 10 %
    md = markdown(result)
    assert "## Sweep scaling on Dask: 16 cells of mpc_ekf_cam1_0to30, 1 s each" in md
    assert "Speedup 2 / 1 workers: **1.90**" in md and "+12.5 % over a direct run" in md
    assert "| 2 | 4.200 | 3.81 |" in md
    # without the measurement (--no-sweep): no section, the goals not measured
    result["sweep_scaling_2_workers"] = None
    result["goals"] = evaluate_goals(result)
    assert {g["goal"]: g["met"] for g in result["goals"]}["sweep_speedup"] is None
    assert "Sweep scaling" not in markdown(result)


@pytest.mark.parametrize(
    ("stop", "needle"),
    [
        (math.inf, "--stop-time inf: must be a positive number of seconds"),
        (math.nan, "--stop-time nan: must be a positive number of seconds"),
        (
            0.0005,
            "--stop-time 0.0005: not a whole number of base steps of 0.001 s after the start "
            "of mpc_ekf_cam1_0to30",
        ),
        (
            1e6,  # 2e9 component steps: hours of wall time, as `capsule-cosim run` refuses
            "mpc_ekf_cam1_0to30.ssp: stop time 1e+06 s means 2.16e+09 component steps, at "
            "least 2.4 h of wall time; add --yes to run it",
        ),
    ],
)
def test_a_bad_stop_time_is_refused_before_anything_runs(
    tmp_path: Path, stop: float, needle: str
) -> None:
    from capsule_cosim.harness.bench.suite import BenchConfig, run_bench
    from capsule_cosim.harness.master import UserError

    out = tmp_path / "bench"
    config = BenchConfig(out=out, stop_time=stop, peers=False, sweep=False, native=False)
    with pytest.raises(UserError) as info:
        run_bench(config)
    assert str(info.value).endswith(needle)
    # The output folder is checked first (an unusable one stops the bench before a
    # build); nothing is written into it.
    assert not any(out.glob("*"))


def test_a_stop_time_is_reported_as_given_not_rounded() -> None:
    # `bench --stop-time 2.5` runs 2.5 s: the report's headings say 2.5 s, not 2 s.
    timed = {
        "wall_s": 0.5,
        "fmu_calls_by_slave": {
            "plant fmi2DoStep": {"calls": 2500, "us_per_call": 9.0, "total_s": 0.02}
        },
    }
    result = bench_result(
        stop_time_s=2.5,
        reps=1,
        osqp_iterations={"median": None, "max": None},
        engines={"master_fmu_timed": timed},
    )
    result["goals"] = evaluate_goals(result)
    md = markdown(result)
    assert "closed loop mpc_ekf_cam1_0to30 for 2.5 s" in md
    assert "## Co-simulation: x, 2.5 s simulated" in md
    assert "over the 2.5 s run" in md


def test_a_quick_run_records_the_repetitions_it_ran(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # `bench --quick --reps 2`: two repetitions ran, and bench.json and bench.md say so.
    from capsule_cosim.harness.bench import suite
    from capsule_cosim.harness.bench.cosim import sha256

    archive = tmp_path / "x.ssp"
    archive.write_bytes(b"archive")
    monkeypatch.setattr(suite, "resolve_archive", lambda scenario: archive)
    scenario = {"name": "mpc_ekf_cam1_0to30", "stop_time_s": 2.0}
    scenario["archive_sha256"] = sha256(archive)
    monkeypatch.setattr(suite, "_scenario_info", lambda a, stop, confirmed: scenario)
    monkeypatch.setattr(suite, "bench_mpc", lambda case, stop, reps: {})
    monkeypatch.setattr(suite, "mpc_parameters", lambda case: {})
    monkeypatch.setattr(suite, "bench_cosim", lambda *args: dict(NO_COSIM))
    out = tmp_path / "bench"
    config = suite.BenchConfig(
        out=out, quick=True, reps=2, stop_time=2.0, sweep=False, native=False
    )
    result = suite.run_bench(config)
    assert result["reps"] == 2
    assert result["quick_note"].startswith("2 repetition(s) and a 2 s stop time instead of 5")
    data = json.loads((out / "bench.json").read_text())
    assert data["quick_note"] == result["quick_note"]
    assert "(--quick: 2 repetition(s) and a 2 s stop time" in (out / "bench.md").read_text()


def test_the_build_log_goes_to_stderr_not_into_the_report(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The CLI prints the Markdown report on stdout; the lines of a build the bench
    # starts go to stderr with its progress, so that `bench > report.md` is the report.
    from capsule_cosim.harness.bench.cosim import resolve_archive
    from capsule_cosim.harness.master import UserError
    from capsule_cosim.harness.scenarios import resolve as resolve_module

    def building(backend: str, names: list[str], log: Any) -> None:
        log("built FMUs: CapsulePlant")
        raise UserError("stop here")

    monkeypatch.setattr(resolve_module, "prepare_inputs", building)
    with pytest.raises(UserError, match="stop here"):
        resolve_archive("mpc_ekf_cam1_0to30")
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "built FMUs: CapsulePlant" in captured.err
