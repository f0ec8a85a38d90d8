"""``capsule-cosim bench``, native section: its quick run has the documented shape.

The figures are checked for shape and sign (positive, finite), never against timings.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from capsule_cosim.harness.bench.native import ENGINES, bench_native
from capsule_cosim.harness.bench.report import evaluate_goals, markdown
from capsule_cosim.harness.fmu.native import skip_reason
from capsule_cosim.harness.scenarios.native import NATIVE_SLOTS

SCENARIO = "mpc_ekf_cam1_0to30"


def _positive(x: object) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0


def result_with(native: dict[str, Any]) -> dict[str, Any]:
    """A benchmark result with nothing else measured, and the native section given."""
    empty = {"median": None, "p99": None, "max": None, "n": 0}
    parts = {"prepare": empty, "update": empty, "solve": empty}
    result: dict[str, Any] = {
        "machine": {
            "cpu_model": "cpu",
            "logical_cores": 2,
            "physical_cores": 2,
            "load_average_start": None,
            "python": "3",
            "packages": {},
        },
        "scenario": {"name": SCENARIO, "stop_time_s": native["stop_time_s"]},
        "reps": 1,
        "quick": False,
        "quick_note": None,
        "created": "now",
        "mpc_case": SCENARIO,
        "mpc_stop_time_s": 1.0,
        "mpc_step_ms": {"20": {**empty, **parts, "osqp_iterations": {"median": 0, "max": 0}}},
        "engines": {},
        "peers": {},
        "overhead": {"fmu_call_us_per_step": None, "noop_slaves_us_per_step": None, "method": "m"},
        "overhead_us_per_step": None,
        "native": native,
    }
    result["goals"] = evaluate_goals(result)
    return result


@pytest.mark.slow
@pytest.mark.long
@pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))
def test_quick_native_bench_shape(tmp_path: Path) -> None:
    native = bench_native(SCENARIO, 2.0, 1, True, tmp_path / "work")
    assert native["skipped"] is None
    assert native["scenario"] == f"{SCENARIO}_native" and native["python_scenario"] == SCENARIO
    assert set(native["step_us"]) == set(NATIVE_SLOTS)
    for slot, e in native["step_us"].items():
        assert e["native_model"] == NATIVE_SLOTS[slot]
        assert e["python_model"] == NATIVE_SLOTS[slot].removesuffix("Native")
        assert len(e["python_us_blocks"]) == len(e["native_us_blocks"]) == 1
        for key in ("python_us", "native_us", "ratio", "python_do_step_us", "native_do_step_us"):
            assert _positive(e[key]), (slot, key, e[key])
        assert e["ratio"] == pytest.approx(e["python_us"] / e["native_us"])
        assert e["do_step_ratio"] == pytest.approx(e["python_do_step_us"] / e["native_do_step_us"])
    host = native["c_host_do_step_us"]
    assert set(host) == set(NATIVE_SLOTS)
    for e in host.values():
        assert _positive(e["python_us"]) and _positive(e["native_us"])
        assert e["ratio"] == pytest.approx(e["python_us"] / e["native_us"])
    assert native["plant_step_ratio"] == host["plant"]["ratio"]
    long = native["plant_long_step"]
    for key in ("python_us_per_ms", "native_us_per_ms", "ratio"):
        assert _positive(long[key]), key
    for engine in ENGINES:
        s = native["engines"][engine]
        assert _positive(s["wall_s"]) and s["reps"] == 1, engine
        assert s["steps_per_component"]["plant"] == 2000
    for key in ("rtf_python_fmu", "rtf_native_fmu", "rtf_ratio"):
        assert _positive(native[key]), key
    assert native["rtf_native_fmu"] == native["engines"]["native_fmu"]["rtf"]

    result = result_with(native)
    goals = {g["goal"]: g for g in result["goals"]}
    assert goals["native_rtf"]["measured"] == native["rtf_native_fmu"]
    assert goals["native_plant"]["measured"] == native["plant_step_ratio"]
    assert goals["native_rtf"]["met"] in (True, False)
    assert goals["native_plant"]["met"] in (True, False)
    md = markdown(result)
    assert "## Native physics" in md
    assert "| plant (CapsulePlant / CapsulePlantNative) |" in md
    assert f"| {SCENARIO}_native |" in md
    assert "native physics FMU backend real-time factor" in md


def test_without_a_compiler_the_section_says_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    native = bench_native(SCENARIO, 2.0, 1, True, tmp_path / "work")
    assert "no C compiler" in native["skipped"] and "\n" not in native["skipped"]
    assert native["rtf_native_fmu"] is None and native["plant_step_ratio"] is None
    assert not (tmp_path / "work").exists()
    result = result_with(native)
    goals = {g["goal"]: g for g in result["goals"]}
    assert goals["native_rtf"]["met"] is None and goals["native_plant"]["met"] is None
    assert f"Not measured: {native['skipped']}." in markdown(result)
