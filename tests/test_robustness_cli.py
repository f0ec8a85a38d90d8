"""``capsule-cosim robustness``: the summary judges every table in the folder."""

from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_reliability_reproduce import alive

from capsule_cosim.harness.cli import robustness as cli

COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "robustness"


def test_a_partial_rerun_keeps_the_verdicts_of_the_other_tables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shutil.copy(COMMITTED / "targets.csv", tmp_path / "targets.csv")
    ran: list[str] = []

    def fake_run(name: str, out: Path, jobs: int = 1) -> Path:
        ran.append(name)
        return Path(shutil.copy(COMMITTED / f"{name}.csv", out / f"{name}.csv"))

    monkeypatch.setattr(cli, "run_sweep", fake_run)
    args = argparse.Namespace(out=tmp_path, only=["exchange"], jobs=1)
    assert cli.main(args) == 0
    assert ran == ["exchange"]
    rows = (tmp_path / "summary.md").read_text().splitlines()[2:]
    assert [r.split("|")[1].strip() for r in rows] == ["exchange", "targets"]
    committed = (COMMITTED / "summary.md").read_text()
    for row in rows:  # the same verdicts and figures as the full run's
        assert row in committed


def test_an_interrupted_run_keeps_the_verdicts_of_the_finished_sweeps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def fake_run(name: str, out: Path, jobs: int = 1) -> Path:
        if name == "substep":
            raise KeyboardInterrupt  # Ctrl-C during the second sweep
        return Path(shutil.copy(COMMITTED / f"{name}.csv", out / f"{name}.csv"))

    monkeypatch.setattr(cli, "run_sweep", fake_run)
    args = argparse.Namespace(out=tmp_path, only=["exchange", "substep"], jobs=1)
    with pytest.raises(KeyboardInterrupt):
        cli.main(args)
    rows = (tmp_path / "summary.md").read_text().splitlines()[2:]
    assert [r.split("|")[1].strip() for r in rows] == ["exchange"]


def test_only_needs_a_sweep_name(capsys: pytest.CaptureFixture[str]) -> None:
    from capsule_cosim.harness.cli.main import main

    with pytest.raises(SystemExit) as exit_:
        main(["robustness", "--only", "--out", "x"])
    assert exit_.value.code == 2
    assert "argument --only: expected at least one argument" in capsys.readouterr().err


def test_every_sweeps_columns_are_its_committed_tables_header() -> None:
    from capsule_cosim.harness.robustness.sweeps import SWEEPS, columns

    for name in SWEEPS:
        header = (COMMITTED / f"{name}.csv").read_text().splitlines()[0]
        assert columns(name) == header.split(","), name


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        # rate_targets.csv as written before the sweep had its jittered rows
        (
            "strategy,maneuver,target_deg,mpc_hz,settling_time_s,overshoot_deg\n"
            "mpc_cam30,0to30,10.0,6.0,3.077,4.214\n",
            "(columns strategy,maneuver,target_deg,mpc_hz,settling_time_s,overshoot_deg;",
        ),
        (
            "strategy,maneuver,target_deg,mpc_hz,jitter_s,settling_time_s,overshoot_deg\n",
            "(no rows;",
        ),
    ],
)
def test_a_table_that_is_not_its_sweeps_is_refused_before_the_sweeps_run(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    table: str,
    needle: str,
) -> None:
    from capsule_cosim.harness.cli.main import main

    (tmp_path / "rate_targets.csv").write_text(table)
    ran: list[str] = []
    monkeypatch.setattr(cli, "run_sweep", lambda name, out, jobs=1: ran.append(name))
    assert main(["robustness", "--only", "exchange", "--out", str(tmp_path)]) == 2
    assert ran == []  # refused at once, not after minutes of sweeps
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(
        f"capsule-cosim robustness: error: {tmp_path / 'rate_targets.csv'}: not a table of "
        "the rate_targets sweep "
    )
    assert needle in err
    assert "run the sweep again with --only rate_targets" in err


def test_a_table_the_run_writes_again_is_not_judged_before_its_sweep(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "targets.csv").write_text("a,b\n1,2\n")
    summaries: list[str] = []

    def fake_run(name: str, out: Path, jobs: int = 1) -> Path:
        if (out / "summary.md").is_file():
            summaries.append((out / "summary.md").read_text())
        return Path(shutil.copy(COMMITTED / f"{name}.csv", out / f"{name}.csv"))

    monkeypatch.setattr(cli, "run_sweep", fake_run)
    args = argparse.Namespace(out=tmp_path, only=["exchange", "targets"], jobs=1)
    assert cli.main(args) == 0
    assert [r.split("|")[1].strip() for r in summaries[0].splitlines()[2:]] == ["exchange"]
    rows = (tmp_path / "summary.md").read_text().splitlines()[2:]
    assert [r.split("|")[1].strip() for r in rows] == ["exchange", "targets"]


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as fh:
        return [int(p) for p in fh.read().split()]


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_stops_the_workers_and_says_so(tmp_path: Path) -> None:
    argv = ["robustness", "--only", "feedback_gain", "--jobs", "2", "--out", str(tmp_path)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "capsule_cosim.harness.cli.main", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        end = time.monotonic() + 60
        while len(workers := _children(proc.pid)) < 2 and time.monotonic() < end:
            time.sleep(0.1)
        time.sleep(3.0)  # the workers are running cases
        assert len(workers) >= 2 and proc.poll() is None
        proc.send_signal(signal.SIGTERM)  # to the parent alone, as `kill PID` does
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143, stderr
    assert stderr == "capsule-cosim robustness: interrupted\n"
    end = time.monotonic() + 10
    while any(alive(p) for p in workers) and time.monotonic() < end:
        time.sleep(0.1)
    assert not any(alive(p) for p in workers)  # no worker left behind
