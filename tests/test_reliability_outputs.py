"""A run's output folder is its own and never inconsistent: no metrics of an earlier run
beside new rows, no half-written metrics.json, one run at a time, a full disk named."""

from __future__ import annotations

import errno
import fcntl
import json
import os
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest

from capsule_cosim.harness.master import CsvSink, UserError
from capsule_cosim.harness.run.session import record_run
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import write_sources

NAME = "onoff_0to30"


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("outputs") / NAME
    write_sources(paper_scenario(NAME), d)
    return d


def _run(sources: Path, out: Path, **kw: Any) -> None:
    record_run(sources, "inprocess", out, Fraction(1), plot=False, **kw)


def test_a_rerun_leaves_no_metrics_of_the_earlier_run_while_it_runs(
    sources: Path, tmp_path: Path
) -> None:
    out = tmp_path / "r"
    _run(sources, out)
    assert json.loads((out / "metrics.json").read_text())["completed"] is True
    seen: list[bool] = []
    # A kill during the rerun leaves what the folder holds now: new rows, and no
    # metrics.json claiming the earlier run completed.
    _run(sources, out, progress=lambda t: seen.append((out / "metrics.json").exists()))
    assert seen and not any(seen)
    assert json.loads((out / "metrics.json").read_text())["completed"] is True


@pytest.mark.parametrize(
    ("stop", "overrides", "needle"),
    [
        # refused by the master's own check of the stop time
        (Fraction(1, 2000), (), "not a whole number of base steps"),
        # refused by a component at its set-up (as a target beyond the coils' reach is)
        (Fraction(1), ("plant.theta_max=0.1", "plant.theta_min=0.2"), "during set-up"),
    ],
)
def test_a_refused_rerun_leaves_the_earlier_run_whole(
    sources: Path, tmp_path: Path, stop: Fraction, overrides: tuple[str, ...], needle: str
) -> None:
    out = tmp_path / "r"
    record_run(sources, "inprocess", out, Fraction(1), plot=True)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"metrics.json", "results.csv", "trajectory.png"} <= set(before)
    with pytest.raises(UserError, match=needle):
        record_run(sources, "inprocess", out, stop, plot=True, overrides=overrides)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_run_killed_while_writing_its_metrics_leaves_no_half_file(
    sources: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "r"
    real = Path.write_text

    def killed_midway(self: Path, data: str, *args: Any, **kwargs: Any) -> int:
        if "metrics" in self.name:
            self.open("w").close()  # opened and truncated, then the process dies
            raise SystemExit(137)
        return real(self, data, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", killed_midway)
    with pytest.raises(SystemExit):
        _run(sources, out)
    metrics = out / "metrics.json"
    assert not metrics.exists() or json.loads(metrics.read_text())


def test_a_second_run_into_a_folder_in_use_is_refused_in_one_line(
    sources: Path, tmp_path: Path
) -> None:
    out = tmp_path / "r"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)  # what a run in progress holds
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(UserError, match=r"--out .*r: another run is writing") as exc:
            _run(sources, out)
        assert "\n" not in str(exc.value)
        assert not (out / "results.csv").exists()
    finally:
        os.close(fd)
    _run(sources, out)  # free again: the lock goes with its holder
    assert (out / "metrics.json").is_file()


@pytest.mark.parametrize("refusal", ["flock", "open"])
def test_a_folder_that_cannot_be_locked_still_takes_the_run(
    refusal: str, sources: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A network mount without locks (ENOLCK), or a folder writable but not readable
    # (mode -wx, for a user other than root): the run goes on unheld, as before.
    from capsule_cosim.harness.run import session

    out = tmp_path / "r"
    if refusal == "flock":

        def no_locks(fd: int, op: int) -> None:
            raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

        monkeypatch.setattr(session.fcntl, "flock", no_locks)
    else:
        real_open = os.open

        def unreadable(path: Any, flags: int, *args: Any, **kwargs: Any) -> int:
            if Path(path) == out and flags == os.O_RDONLY:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
            return real_open(path, flags, *args, **kwargs)

        monkeypatch.setattr(session.os, "open", unreadable)
    _run(sources, out)
    assert json.loads((out / "metrics.json").read_text())["completed"] is True


def test_a_full_disk_names_the_csv_and_the_rows_it_keeps(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    sink = CsvSink(path, ["plant.theta"])
    sink.write_rows([0.0, 0.001], [[0.1], [0.2]])

    class Full:
        def __init__(self, fh: Any) -> None:
            self.fh = fh

        def write(self, text: str) -> int:
            raise OSError(28, "No space left on device")

        def __getattr__(self, name: str) -> Any:
            return getattr(self.fh, name)

    sink._fh = Full(sink._fh)  # type: ignore[assignment]
    with pytest.raises(OSError) as exc:
        sink.write_rows([0.002], [[0.3]])
    assert exc.value.filename == str(path)
    assert exc.value.errno == 28
    assert "rows up to t = 0.001 s kept" in str(exc.value)
    assert path.read_bytes() == b"time,plant.theta\r\n0.0,0.1\r\n0.001,0.2\r\n"


def test_a_sweep_killed_while_writing_its_settings_leaves_a_folder_that_reruns(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from capsule_cosim.harness.sweep.table import SETTINGS, ResultStore

    columns = [("cell", "string"), ("status", "string")]
    out = tmp_path / "s"
    ResultStore(out, columns, {"stop_time": 1.0}).open({"x": "d1"})
    real = Path.write_text

    def killed_midway(self: Path, data: str, *args: Any, **kwargs: Any) -> int:
        if SETTINGS in self.name:
            self.open("w").close()  # opened and truncated, then the process dies
            raise SystemExit(137)
        return real(self, data, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", killed_midway)
    with pytest.raises(SystemExit):
        ResultStore(out, columns, {"stop_time": 1.0}).open({"x": "d1"})
    monkeypatch.undo()
    assert json.loads((out / SETTINGS).read_text())["settings"] == {"stop_time": 1.0}
    ResultStore(out, columns, {"stop_time": 1.0}).open({"x": "d1"})  # a rerun is accepted
