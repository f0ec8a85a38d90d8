"""Results that survive: streamed CSV, flat memory, metrics of what ran, clean stops."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tracemalloc
from fractions import Fraction
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from fmpy.util import read_csv

from capsule_cosim.harness.master import (
    CsvSink,
    TimeSeriesObserver,
    UserError,
)
from capsule_cosim.harness.master.observers import csv_row
from capsule_cosim.harness.run import control as control_module
from capsule_cosim.harness.run.accumulate import MetricsSink, SparseRecord
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.run.control import RunControl, check_projection, pace_guard
from capsule_cosim.harness.run.metrics import compute_metrics
from capsule_cosim.harness.run.session import controller_settings, record_run
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import load_scenario, write_sources

NAME = "mpc_cam30_0to30"


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("streaming") / NAME
    write_sources(paper_scenario(NAME), d)
    return d


class Spy:
    """A sink that remembers each chunk, and what the CSV file held when it came."""

    def __init__(self, csv: Path | None = None) -> None:
        self.chunks: list[list[float]] = []
        self.lines_on_disk: list[int] = []
        self.csv = csv

    def write_rows(self, time: list[float], rows: list[list[float]]) -> None:
        self.chunks.append(list(time))
        if self.csv is not None:
            self.lines_on_disk.append(self.csv.read_bytes().count(b"\n"))

    def close(self) -> None:
        pass


def test_the_csv_is_written_chunk_by_chunk_and_equals_the_record(
    sources: Path, tmp_path: Path
) -> None:
    csv = tmp_path / "results.csv"
    spy = Spy(csv)
    loaded = load_scenario(sources, backend="inprocess")
    r = run_loaded(loaded, "inprocess", Fraction(3), csv_path=csv, make_sinks=lambda names: [spy])
    times = [t for chunk in spy.chunks for t in chunk]
    assert times == list(r.data["time"])  # every row once, in order
    assert len(spy.chunks) >= 6
    for chunk in spy.chunks:
        assert chunk[-1] - chunk[0] <= 0.5 + 1e-9
    # The CSV sink comes first: when a chunk reaches the next sink it is on disk.
    rows_before = np.cumsum([len(c) for c in spy.chunks])
    assert [n - 1 for n in spy.lines_on_disk] == list(rows_before)
    names = [k for k in r.data if k != "time"]
    expected = "".join(
        ",".join(cells) + "\r\n"
        for cells in [
            ["time", *names],
            *(
                csv_row(float(t), [float(r.data[k][i]) for k in names])
                for i, t in enumerate(r.data["time"])
            ),
        ]
    )
    assert csv.read_bytes().decode() == expected
    back = read_csv(str(csv))
    assert np.array_equal(back["plant.theta"], r.data["plant.theta"])


@pytest.mark.slow
class _FullDisk:
    """A file handle that takes only half of each write, then reports a full disk."""

    def __init__(self, fh: object) -> None:
        self.fh = fh

    def write(self, text: str) -> int:
        self.fh.write(text[: len(text) // 2])  # type: ignore[attr-defined]
        self.fh.flush()  # type: ignore[attr-defined]
        raise OSError(28, "No space left on device")

    def __getattr__(self, name: str) -> object:
        return getattr(self.fh, name)


def test_a_full_disk_keeps_the_whole_rows_written_before_it(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    sink = CsvSink(path, ["plant.theta"])
    sink.write_rows([0.0, 0.001], [[0.1], [0.2]])
    sink._fh = _FullDisk(sink._fh)  # type: ignore[assignment]
    with pytest.raises(OSError, match="No space left"):
        sink.write_rows([0.002, 0.003], [[0.3], [0.4]])
    assert path.read_bytes() == b"time,plant.theta\r\n0.0,0.1\r\n0.001,0.2\r\n"
    sink.close()  # closed already: nothing more is written


@pytest.mark.slow
@pytest.mark.long
def test_a_streaming_recorder_keeps_memory_flat(tmp_path: Path) -> None:
    """The observer, the CSV file, the metrics and the figure's record hold a bounded
    number of rows (here small bounds): the peak memory of 100 000 rows is that of
    20 000 rows, where a kept record grows with the rows."""
    variables = ["plant.theta", "estimator.theta_hat", *(f"driver.i{j}" for j in range(1, 5))]
    variables += [f"extra.y{k}" for k in range(12)]

    class Values:
        values: ClassVar[list[list[float]]] = [[0.1 * (k + 1) for k in range(len(variables))]]

        @staticmethod
        def refresh(slaves: list[int]) -> None:
            """The outputs are always read (the algorithm's lazy read)."""

    def peak(rows: int, streamed: bool) -> int:
        obs = TimeSeriesObserver(variables, Fraction(1, 1000), keep=not streamed)
        obs._index = [(0, k) for k in range(len(variables))]
        if streamed:
            obs.sinks = [
                CsvSink(tmp_path / f"r{rows}.csv", variables),
                MetricsSink(variables, 0.5, 1.0, block_rows=4096),
                SparseRecord(variables, max_rows=2048),
            ]
        tracemalloc.start()
        try:
            for k in range(rows):
                obs.observe(k / 1000, Values, k)  # type: ignore[arg-type]
            obs.close()
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    short, long = peak(20_000, True), peak(100_000, True)
    assert long - short < 0.5e6, (short, long)
    kept_short, kept_long = peak(20_000, False), peak(60_000, False)
    assert kept_long - kept_short > 8e6  # what streaming saves


def test_the_metrics_gathered_in_chunks_are_those_of_the_whole_record(sources: Path) -> None:
    loaded = load_scenario(sources, backend="inprocess")
    ref, t0 = controller_settings(loaded)
    sinks: dict[str, MetricsSink] = {}

    def make(names: tuple[str, ...]) -> list[MetricsSink]:
        sinks["one"] = MetricsSink(names, ref, t0)
        sinks["many"] = MetricsSink(names, ref, t0, block_rows=777)
        return [sinks["one"], sinks["many"]]

    r = run_loaded(loaded, "inprocess", Fraction(8), make_sinks=make)
    whole = compute_metrics(r.data, ref, t0)
    assert whole["settled"]  # the run is long enough to settle: every metric is exercised
    assert sinks["one"].metrics() == whole  # bit for bit
    many = sinks["many"].metrics()
    assert many.keys() == whole.keys()
    for key, value in whole.items():
        if key in ("iae_deg_s", "estimate_rms_deg"):  # sums in another order
            assert many[key] == pytest.approx(value, rel=1e-12)
        else:
            assert many[key] == value, key


def test_the_figure_record_thins_by_doubling_its_stride() -> None:
    record = SparseRecord(["plant.theta"], max_rows=4)
    record.write_rows([float(k) for k in range(10)], [[float(-k)] for k in range(10)])
    data = record.arrays()
    assert record.stride == 4
    assert list(data["time"]) == [0.0, 4.0, 8.0]
    assert list(data["plant.theta"]) == [0.0, -4.0, -8.0]


@pytest.mark.slow
def test_a_normal_run_writes_what_an_in_memory_record_would(sources: Path, tmp_path: Path) -> None:
    run = record_run(sources, "inprocess", tmp_path / "out", plot=False)
    loaded = load_scenario(sources, backend="inprocess")
    kept = run_loaded(loaded, "inprocess", step_timeout=None)
    ref, t0 = controller_settings(loaded)
    names = [k for k in kept.data if k != "time"]
    lines = [["time", *names]]
    lines += [
        csv_row(float(t), [float(kept.data[k][i]) for k in names])
        for i, t in enumerate(kept.data["time"])
    ]
    assert (tmp_path / "out" / "results.csv").read_bytes().decode() == "".join(
        ",".join(cells) + "\r\n" for cells in lines
    )
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    whole = compute_metrics(kept.data, ref, t0)
    assert {k: metrics[k] for k in whole} == whole
    assert metrics["completed"] is True and "stopped" not in metrics
    assert run.result.rows == kept.data["time"].size == 20001


def test_progress_bar_shows_the_time_left(
    sources: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    record_run(sources, "inprocess", tmp_path / "out", Fraction(3), plot=False, show_progress=True)
    err = capsys.readouterr().err
    assert "3.0/3.0 s simulated" in err
    assert "<" in err.rsplit("simulated", 1)[1]  # [elapsed<remaining]


def test_a_run_projected_over_an_hour_needs_confirming(
    sources: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    loaded = load_scenario(sources, backend="inprocess")
    with pytest.raises(
        UserError, match=r"stop time 1e\+08 s means .* at least 86.4 h of wall time; add --yes"
    ):
        check_projection(loaded, Fraction(10**8), "inprocess", confirmed=False)
    check_projection(loaded, Fraction(10**8), "inprocess", confirmed=True)
    check_projection(loaded, Fraction(20), "fmu", confirmed=False)
    # measured pace: 1 s simulated per 2 s of wall time, 10^4 s to go
    clock = iter([0.0, 2.0, 2.0])
    monkeypatch.setattr(control_module._time, "perf_counter", lambda: next(clock))
    control = RunControl()
    guard = pace_guard(control, 0.0, 1e4, confirmed=False)
    guard(1.0)
    assert control.stop is not None and control.stop.reason == "projection"
    assert "stopped at t = 1.000 s" in control.stop.message and "--yes" in control.stop.message
    assert control.stop.exit_code == 2
    confirmed = RunControl()
    pace_guard(confirmed, 0.0, 1e4, confirmed=True)(1.0)
    assert confirmed.stop is None


def _cli(out: Path, tmp: Path, scenario: str, backend: str, *extra: str) -> subprocess.Popen[str]:
    tmp.mkdir(exist_ok=True)
    env = dict(os.environ, TMPDIR=str(tmp))
    cmd = [sys.executable, "-m", "capsule_cosim.harness.cli.main", "run", scenario]
    cmd += ["--backend", backend, "--out", str(out), "--no-plot", *extra]
    # A session of its own: a signal to its process group reaches nothing of the tests'.
    return subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _wait_for_rows(csv: Path, proc: subprocess.Popen[str], rows: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if csv.is_file() and csv.read_bytes().count(b"\n") > rows:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{csv} did not reach {rows} rows")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("signum", "code", "backend"),
    [
        (signal.SIGTERM, 143, "fmu"),
        (signal.SIGINT, 130, "fmu"),
        (signal.SIGTERM, 143, "inprocess"),
        (signal.SIGINT, 130, "isolate"),  # as Ctrl-C in a terminal: to the whole group
        (signal.SIGTERM, 143, "isolate"),
    ],
)
def test_a_signal_during_a_20_s_run_keeps_every_row_and_the_metrics(
    signum: int, code: int, backend: str, sources: Path, tmp_path: Path
) -> None:
    scenario = str(sources) if backend == "inprocess" else NAME
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    if backend == "isolate":
        proc = _cli(out, tmp, scenario, "fmu", "--isolate")
    else:
        proc = _cli(out, tmp, scenario, backend)
    _wait_for_rows(out / "results.csv", proc, 2000, timeout=120)
    if backend == "isolate":  # the signal reaches the process group, children too
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    line = stderr.strip().splitlines()[-1]
    assert line.startswith("capsule-cosim run: interrupted at t = ")
    assert signal.Signals(signum).name in line
    reached = float(line.split("t = ")[1].split(" s")[0])
    data = read_csv(str(out / "results.csv"))
    t = data["time"]
    assert 2.0 <= t[-1] < 20.0
    assert reached - t[-1] <= 1.0  # at most 1 s of simulated time lost
    assert np.allclose(np.diff(t), 1e-3)  # every row from the start, none missing
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is False and metrics["stop_time_s"] == t[-1]
    assert signal.Signals(signum).name in metrics["stopped"]
    assert list(tmp.iterdir()) == []  # no temporary folder left behind


@pytest.mark.slow
def test_a_killed_run_keeps_the_rows_up_to_its_last_chunk(tmp_path: Path) -> None:
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    proc = _cli(out, tmp, NAME, "fmu")
    csv = out / "results.csv"
    _wait_for_rows(csv, proc, 3000, timeout=120)
    on_disk = csv.read_bytes()
    proc.kill()
    proc.communicate(timeout=60)
    after = csv.read_bytes()
    assert after.startswith(on_disk) and after.endswith(b"\r\n")  # whole rows only
    t = read_csv(str(csv))["time"]
    assert t[-1] >= 3.0 and np.allclose(np.diff(t), 1e-3)
