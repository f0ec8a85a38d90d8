"""``capsule-cosim run`` end to end on one scenario with a short stop time; the command
line's refusals and interruptions."""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fmpy.util import read_csv

from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli import main as cli_main
from capsule_cosim.harness.master import SlaveError
from capsule_cosim.harness.run import session
from capsule_cosim.harness.run.control import Stop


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


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "mpc_cam30_0to30", "--exchange", "foo"], "argument --exchange: invalid choice"),
        (["robustness", "--only", "nosuch"], "argument --only"),
        (["sweep", "x.toml", "--out", "o", "--workers", "abc"], "argument --workers"),
        (["nosuch"], "argument COMMAND: invalid choice: 'nosuch'"),
        ([], "the following arguments are required: COMMAND"),
        *(
            (argv, f"argument {named}: an empty path (use . for the current folder)")
            for named, argv in (
                ("--out", ["run", "mpc_cam30_0to30", "--out", ""]),
                ("--out", ["analyze", "--out", ""]),
                ("--out", ["reproduce", "--out", " "]),
                ("--out", ["sweep", "x.toml", "--out", ""]),
                ("--out", ["lut", "generate", "--out", ""]),
                ("--out", ["peer", "--role", "estimator", "--out", ""]),
                ("--fmu", ["swap", "x", "--slot", "camera", "--out", "x.ssp", "--fmu", ""]),
                ("fmu", ["check-slot", "--slot", "camera", ""]),
            )
        ),
        # an empty SCENARIO would be the current folder: run it, and write results/ there
        *(
            (argv, f"argument {named}: an empty scenario (use . for the current folder)")
            for named, argv in (
                ("scenario", ["run", "", "--backend", "inprocess"]),
                ("scenario", ["swap", " ", "--slot", "camera", "--fmu", "x", "--out", "x.ssp"]),
                ("--scenario", ["bench", "--scenario", ""]),
                (
                    "--scenario",
                    ["peer", "--role", "controller", "--listen", "127.0.0.1:0", "--scenario", ""],
                ),
            )
        ),
    ],
)
def test_an_argument_the_parser_refuses_is_one_line(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli_main.main(argv)
    assert exit_.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("capsule-cosim") and ": error: " in line and needle in line
    assert line.endswith("--help)")


def test_ctrl_c_while_the_libraries_load_is_an_interruption(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def interrupted(selected: str | None) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_main, "build_parser", interrupted)
    assert cli_main.main(["run", "mpc_cam30_0to30"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["capsule-cosim run: interrupted"]


def test_a_second_signal_inside_an_fmus_set_up_is_an_interruption(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The FMU turns the exception the second signal raised in its code into its own
    failure; the run reports the interruption, not a bad input."""

    def set_up_interrupted(loaded: Any, backend: str, **kw: Any) -> Any:
        kw["control"].request(Stop("signal", "SIGINT received", signal.SIGINT))
        raise SlaveError("plant", math.nan, "initialisation: Fatal py exception: Interrupted")

    monkeypatch.setattr(session, "run_loaded", set_up_interrupted)
    argv = ["run", "mpc_cam30_0to30", "--backend", "inprocess", "--out", str(tmp_path / "o")]
    assert cli_main.main(argv) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["capsule-cosim run: interrupted"]


def test_a_run_from_a_later_start_time_reports_its_own_span(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SSP's startTime may be after 0: the summary and the real-time factor count the
    simulated span from it."""
    folder = tmp_path / "late"
    shutil.copytree(workspace.SCENARIO_SOURCES / "mpc_cam30_0to30", folder)
    ssd = folder / "SystemStructure.ssd"
    ssd.write_text(ssd.read_text().replace('startTime="0.0"', 'startTime="1.5"', 1))
    argv = ["run", str(folder), "--backend", "inprocess", "--stop-time", "2", "--no-plot"]
    assert cli_main.main([*argv, "--out", str(tmp_path / "o")]) == 0
    summary = capsys.readouterr().out.strip().splitlines()[-1]
    assert " 0.5 s simulated in " in summary
    rows = read_csv(str(tmp_path / "o" / "results.csv"))
    assert (rows["time"][0], rows["time"][-1]) == (1.5, 2.0)


def test_a_run_without_a_figure_leaves_none_from_an_earlier_run(tmp_path: Path) -> None:
    out = tmp_path / "o"
    base = ["run", "mpc_cam30_0to30", "--backend", "inprocess", "--stop-time", "2"]
    assert cli_main.main([*base, "--out", str(out)]) == 0
    assert (out / "trajectory.png").is_file()
    assert cli_main.main([*base, "--out", str(out), "--no-plot"]) == 0
    assert (out / "results.csv").is_file() and not (out / "trajectory.png").exists()


@pytest.mark.parametrize(
    ("refused", "needle"),
    [
        (["--stop-time", "0.2005"], "stop time 0.2005 s is not a whole number of base steps"),
        (["--stop-time", "0.2", "--isolate"], "--isolate runs FMUs in child processes"),
    ],
)
def test_a_refused_run_leaves_the_outputs_of_an_earlier_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], refused: list[str], needle: str
) -> None:
    """Bad input is refused before the run starts: the earlier run's metrics.json and
    figure in the same folder stay as they were."""
    out = tmp_path / "o"
    base = ["run", "mpc_cam30_0to30", "--backend", "inprocess", "--out", str(out)]
    assert cli_main.main([*base, "--stop-time", "0.2"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"results.csv", "metrics.json", "trajectory.png"} <= set(before)
    capsys.readouterr()
    assert cli_main.main([*base, *refused]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert needle in line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
