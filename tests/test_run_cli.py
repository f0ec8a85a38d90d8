"""``capsule-cosim run`` end to end on one scenario with a short stop time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from fmpy.util import read_csv

from capsule_cosim.harness import workspace


def test_run_end_to_end(tmp_path: Path) -> None:
    from capsule_cosim.harness.fmu.build import build_fmus
    from capsule_cosim.harness.ssp import pack
    from capsule_cosim.harness.workspace import SCENARIO_SOURCES as SCENARIO_DIR

    build_fmus(workspace.fmu_dir())
    name = "mpc_cam30_90to30"
    archive = pack(SCENARIO_DIR / name, tmp_path / f"{name}.ssp", workspace.fmu_dir())
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "capsule_cosim.harness.cli.main",
        "run",
        str(archive),
        "--stop-time",
        "1.5",
        "--out",
        str(out),
    ]
    for _ in range(2):  # exits cleanly repeatedly (pythonfmu teardown)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
    assert "\r[" not in proc.stderr  # no progress bar without a terminal
    res = read_csv(str(out / "results.csv"))
    assert res.dtype.names[0] == "time" and "plant.theta" in res.dtype.names
    assert len(res) == 1501 and res["time"][-1] == 1.5
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "settling_time_s",
        "settled",
        "overshoot_deg",
        "iae_deg_s",
        "peak_current_a",
        "estimate_rms_deg",
    ):
        assert key in m
    assert m["completed"] is True and m["backend"] == "fmu"
    assert (out / "trajectory.png").stat().st_size > 1000
