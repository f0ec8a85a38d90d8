"""Bad sweep input refused up front: one line, exit 2, nothing started, nothing written."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from capsule_cosim.harness.cli import main as cli
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.sweep import load_spec, run_sweep, runner

ROOT = Path(__file__).resolve().parents[1]
NAME = "mpc_cam30_0to30"
SPEC = """
scenario = "{scenario}"
backend = "inprocess"
stop_time = {stop}
metrics = ["iae_deg_s"]
[[axes]]
parameter = "plant.alpha"
values = [1.0, 0.9]
"""


def _spec(tmp_path: Path, stop: str = "2.0", scenario: str = NAME) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(SPEC.format(scenario=scenario, stop=stop))
    return path


def _refused(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one stderr line of a ``capsule-cosim sweep`` refused with exit status 2."""
    assert cli.main(["sweep", *args]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("capsule-cosim sweep: error: "), err
    assert captured.out == ""
    return err[0]


def test_a_spec_that_is_not_utf8_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, out = tmp_path / "b.toml", tmp_path / "out"
    path.write_bytes(b"\x00\x01\x02\xff\xfe")
    message = f"file {path}: not UTF-8 text (byte 0xff at offset 3)"
    with pytest.raises(UserError) as info:
        load_spec(path)
    assert str(info.value) == message
    assert _refused([str(path), "--out", str(out)], capsys) == (
        f"capsule-cosim sweep: error: {message}"
    )
    assert not out.exists()


@pytest.mark.parametrize(
    "scenario",
    [NAME, str(ROOT / "ssp_scenarios" / NAME)],
    ids=["generated", "override"],
)
def test_a_stop_time_off_the_base_step_is_refused_before_dask(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], scenario: str
) -> None:
    path, out = _spec(tmp_path, "0.0005", scenario), tmp_path / "out"
    line = _refused([str(path), "--out", str(out)], capsys)
    assert line == (
        f"capsule-cosim sweep: error: file {path}: stop_time 0.0005 s is not a whole number "
        f"of base steps of 0.001 s after the start of scenario {scenario}"
    )
    assert not out.exists()  # no results.csv, no sweep.json: nothing ran
    with pytest.raises(UserError, match="not a whole number of base steps"):
        run_sweep(load_spec(path), out, workers=1, log=lambda _: None)
    assert not out.exists()


def test_a_stop_time_projected_over_an_hour_needs_yes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, out = _spec(tmp_path, "1e9"), tmp_path / "out"
    line = _refused([str(path), "--out", str(out)], capsys)
    assert f"file {path}: stop_time 1e+09 s means " in line
    assert f"component steps in a cell of scenario {NAME}" in line and "add --yes" in line
    assert not out.exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--workers", "0"], "--workers 0: must be at least 1"),
        (["--workers", "-3"], "--workers -3: must be at least 1"),
        (
            ["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"],
            "--workers applies to the local cluster; omit it with --scheduler",
        ),
    ],
    ids=["zero", "negative", "with-scheduler"],
)
def test_bad_cluster_options_are_refused_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    path, out = _spec(tmp_path), tmp_path / "out"
    line = _refused([str(path), "--out", str(out), *extra], capsys)
    assert line == f"capsule-cosim sweep: error: {message}"
    assert not out.exists()
    workers = int(extra[1])
    scheduler = extra[3] if len(extra) > 2 else None
    with pytest.raises(UserError, match=message):
        run_sweep(load_spec(path), out, scheduler=scheduler, workers=workers, log=print)
    assert capsys.readouterr().out == ""  # refused before the first log line
    assert not out.exists()


def test_a_scheduler_out_of_reach_is_refused_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(runner, "CONNECT_TIMEOUT_S", 1.0)
    path, out = _spec(tmp_path), tmp_path / "out"
    with socket.socket() as probe:  # a port that nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    line = _refused([str(path), "--out", str(out), "--scheduler", address], capsys)
    assert line.startswith(f"capsule-cosim sweep: error: --scheduler {address}: cannot connect")
    assert not out.exists()


def test_a_bad_stability_map_is_refused_before_the_cells_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, out = _spec(tmp_path), tmp_path / "out"
    bad = tmp_path / "map.csv"
    bad.write_text("a,b\n1,2\n")
    line = _refused([str(path), "--out", str(out), "--stability-map", str(bad)], capsys)
    assert f"file {bad}: a stability map needs the columns" in line
    assert not out.exists()


def test_an_out_folder_that_cannot_be_made_is_refused_before_the_scenarios_load(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "taken"
    taken.write_text("a file")
    path = _spec(tmp_path)
    line = _refused([str(path), "--out", str(taken / "x")], capsys)
    assert (
        line
        == f"capsule-cosim sweep: error: --out {taken / 'x'}: cannot write there (Not a directory)"
    )
    line = _refused([str(path), "--out", str(taken)], capsys)
    assert line == f"capsule-cosim sweep: error: --out {taken}: is a file, not a folder"
