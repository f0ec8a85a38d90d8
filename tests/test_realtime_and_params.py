"""``capsule-cosim run --realtime`` paces to the wall clock; ``--param`` sets a parameter."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from capsule_cosim.harness.master.pacing import WAKE_S, RealTimePacer


def _run(tmp_path: Path, *extra: str) -> tuple[subprocess.CompletedProcess[str], dict]:
    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "capsule_cosim.harness.cli.main", "run", "mpc_cam30_0to30"]
    cmd += ["--backend", "inprocess", "--no-plot", "--out", str(out), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    metrics = (
        json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").is_file() else {}
    )
    return proc, metrics


@pytest.mark.slow
def test_realtime_run_takes_its_simulated_time(tmp_path: Path) -> None:
    proc, m = _run(tmp_path, "--stop-time", "3", "--realtime")
    assert proc.returncode == 0, proc.stderr
    assert m["wall_time_s"] == pytest.approx(3.0, abs=0.2)
    assert isinstance(m["rt_overruns"], int) and m["rt_overruns"] >= 0
    assert 0.0 <= m["rt_lateness_p99_ms"] < 100.0


@pytest.mark.slow
def test_rt_factor_scales_the_wall_time(tmp_path: Path) -> None:
    proc, m = _run(tmp_path, "--stop-time", "2", "--realtime", "--rt-factor", "2")
    assert proc.returncode == 0, proc.stderr
    assert m["wall_time_s"] == pytest.approx(1.0, abs=0.2)
    assert m["rt_factor"] == 2.0


def test_pacer_counts_late_instants_as_overruns() -> None:
    p = RealTimePacer(1000.0)  # 10 ms of simulated time is due 10 us later
    for k in range(5):
        p.observe(k * 0.01, None)  # type: ignore[arg-type]
    assert len(p.lateness) == 4
    assert p.overruns == sum(1 for x in p.lateness if x > 1e-5)
    with pytest.raises(ValueError, match="finite positive"):
        RealTimePacer(0.0)


def test_a_stop_request_ends_the_pacers_wait() -> None:
    """At 1e-6 times real time the next instant is due in hours; a stop ends the wait
    within a slice of the sleep."""
    p = RealTimePacer(1e-6)
    p.observe(0.0, None)  # type: ignore[arg-type]
    asked = time.monotonic() + 0.2
    p.stopped = lambda: time.monotonic() >= asked
    p.observe(0.01, None)  # type: ignore[arg-type]
    assert asked <= time.monotonic() < asked + 5 * WAKE_S


@pytest.mark.parametrize(
    ("extra", "code", "needle"),
    [
        (["--rt-factor", "0.001"], 2, "at 0.001 times real time takes 5.56 h of wall time"),
        (["--rt-factor", "1e-9"], 2, "add --yes to run it"),
    ],
)
def test_a_paced_run_projected_over_an_hour_needs_confirming(
    tmp_path: Path, extra: list[str], code: int, needle: str
) -> None:
    proc, _ = _run(tmp_path, "--stop-time", "20", "--realtime", *extra)
    assert proc.returncode == code
    (line,) = proc.stderr.strip().splitlines()
    assert needle in line


@pytest.mark.slow
def test_param_overrides_a_parameter_for_one_run(tmp_path: Path) -> None:
    """theta_ref 25 deg through --param: the run settles at 25 deg, not 30."""
    proc, _ = _run(tmp_path, "--stop-time", "8", "--param", "controller.theta_ref=0.4363323")
    assert proc.returncode == 0, proc.stderr
    rows = (tmp_path / "r" / "results.csv").read_text().splitlines()
    header = rows[0].split(",")
    last = dict(zip(header, rows[-1].split(","), strict=True))
    assert float(last["plant.theta"]) == pytest.approx(0.4363, abs=0.05)


@pytest.mark.parametrize(
    ("item", "culprit"),
    [
        ("nocomponent.x=1", "nocomponent"),
        ("controller.nosuch=1", "nosuch"),
        ("controller.theta_ref", "controller.theta_ref"),
    ],
)
def test_bad_param_is_one_line(tmp_path: Path, item: str, culprit: str) -> None:
    proc, _ = _run(tmp_path, "--stop-time", "1", "--param", item)
    assert proc.returncode == 2
    assert culprit in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
