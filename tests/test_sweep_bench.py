"""The sweep-scaling benchmark: its entry of bench.json, on a small sweep."""

from __future__ import annotations

import math

import pytest

from capsule_cosim.harness.bench.sweep_scaling import (
    OVERHEAD_GOAL,
    QUICK_STOP_S,
    SPEEDUP_GOAL,
    bench_sweep_scaling,
)


@pytest.mark.slow
@pytest.mark.long
def test_sweep_scaling_entry() -> None:
    d = bench_sweep_scaling("mpc_cam30_0to30", quick=True, cells=4)
    assert (d["cells"], d["stop_time_s"]) == (4, QUICK_STOP_S)
    assert d["workers_1"]["workers_used"] == 1 and d["workers_2"]["workers_used"] == 2
    for n in ("workers_1", "workers_2"):
        entry = d[n]
        assert entry["cells_s"] > 0 and entry["run_s"] > 0
        assert entry["cells_per_s"] == pytest.approx(4 / entry["run_s"])
    assert d["speedup_2_over_1"] == pytest.approx(d["workers_1"]["run_s"] / d["workers_2"]["run_s"])
    assert math.isfinite(d["overhead_per_task"]) and d["overhead_per_task"] > -1
    assert d["workers_1"]["cells_s"] <= d["workers_1"]["run_s"]  # one worker: one at a time
    assert 0 <= d["outside_cell_s_per_task"] < d["task_s_per_cell"]
    assert d["speedup_met"] == (d["speedup_2_over_1"] >= SPEEDUP_GOAL)
    assert d["overhead_met"] == (d["overhead_per_task"] <= OVERHEAD_GOAL)
