"""A step that never returns, an FMU that crashes, a second signal: the run stops, names it,
keeps its rows."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
import zipfile
from collections.abc import Mapping, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy.util import read_csv
from test_fmu_support import temp_copy_of_sources

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.fmu.build import build_fmus
from capsule_cosim.harness.master import (
    ParamValue,
    ProcessSlave,
    Slave,
    SlaveError,
    StepWatchdog,
    Variable,
)
from capsule_cosim.harness.run.assemble import RunResult, run_loaded
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import load_scenario, pack, write_sources

NAME = "mpc_cam30_0to30"
FAULT_AT = 0.5
"""Simulated time from which the faulty IMU misbehaves, s."""


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("watchdog") / NAME
    write_sources(paper_scenario(NAME), d)
    return d


class Stuck(Slave):
    """A slave whose step is under way for ever (its counter stays odd)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.beat = 7

    @property
    def variables(self) -> Mapping[str, Variable]:
        return {}

    def setup(self, start_values: Mapping[str, ParamValue], start_time: float) -> None: ...
    def set_inputs(self, values: Sequence[float]) -> None: ...
    def do_step(self, t: float, h: float) -> None: ...
    def get_outputs(self) -> list[float]:
        return []

    def set_value(self, name: str, value: float) -> None: ...
    def get_value(self, name: str) -> float:
        return 0.0


def test_the_watchdog_names_the_slave_whose_step_does_not_return() -> None:
    busy, idle = Stuck("estimator"), Stuck("camera")
    idle.beat = 8  # between steps
    hangs = []
    stuck = threading.Event()
    dog = StepWatchdog(
        [idle, busy],
        0.3,
        lambda: 1.25,
        on_hang=hangs.append,
        on_stuck=lambda h: stuck.set(),
        grace_s=0.2,
        interrupt=False,  # nothing runs in this thread's steps to interrupt
    )
    t0 = time.monotonic()
    dog.start()
    assert stuck.wait(5.0)
    dog.stop()
    assert 0.3 <= time.monotonic() - t0 < 2.0
    assert [h.component for h in hangs] == ["estimator"]
    assert hangs[0].message() == (
        "component estimator failed at t = 1.250000 s: its step did not return within "
        "0.3 s of wall time (step timeout)"
    )


def test_a_slave_that_keeps_stepping_is_not_a_hang() -> None:
    s = Stuck("plant")
    dog = StepWatchdog([s], 0.3, lambda: 0.0)
    dog.start()
    for _ in range(40):
        s.beat += 2
        time.sleep(0.025)
    dog.stop()
    assert dog.hang is None


@pytest.mark.parametrize("how", ["sleep", "busy"])
def test_a_hung_in_process_step_is_stopped_and_named(
    how: str, sources: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    imu = COMPONENTS["Imu"].block
    step = imu.do_step

    def hang(self: object, t: float, h: float) -> None:
        if t >= FAULT_AT:
            if how == "sleep":
                time.sleep(1e6)
            while True:
                pass
        step(self, t, h)  # type: ignore[arg-type]

    monkeypatch.setattr(imu, "do_step", hang)
    csv = tmp_path / "results.csv"
    t0 = time.monotonic()
    loaded = load_scenario(sources, backend="inprocess")
    r = run_loaded(loaded, "inprocess", Fraction(2), csv_path=csv, step_timeout=0.5)
    assert time.monotonic() - t0 < 10
    assert r.error is not None and r.error.component == "imu" and r.error.time == FAULT_AT
    assert "within 0.5 s of wall time (step timeout)" in str(r.error)
    t = read_csv(str(csv))["time"]
    assert t[-1] == FAULT_AT and np.allclose(np.diff(t), 1e-3)


HARD_HANG = """
import signal, sys, time
from capsule_cosim.components.registry import COMPONENTS
imu = COMPONENTS["Imu"].block
step = imu.do_step
def hang(self, t, h):
    if t >= {fault}:
        signal.pthread_sigmask(signal.SIG_BLOCK, {{signal.SIGUSR1}})  # deaf to the interrupt
        time.sleep(1e6)
    step(self, t, h)
imu.do_step = hang
from capsule_cosim.harness.workspace import process_folder
process_folder("capsule-cosim-scenario-")  # as a scenario resolved from stale sources has
from capsule_cosim.harness.cli.main import main
sys.exit(main())
"""


@pytest.mark.slow
def test_a_step_deaf_to_the_interrupt_ends_the_process_with_its_outputs(
    sources: Path, tmp_path: Path
) -> None:
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    cmd = [sys.executable, "-c", HARD_HANG.format(fault=FAULT_AT), "run", str(sources)]
    cmd += ["--backend", "inprocess", "--out", str(out), "--step-timeout", "1", "--no-plot"]
    t0 = time.monotonic()
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, env=dict(os.environ, TMPDIR=str(tmp))
    )
    assert proc.returncode == 1, proc.stderr
    assert time.monotonic() - t0 < 30
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "component imu failed at t = 0.500000 s" in lines[0]
    assert "within 1 s of wall time (step timeout)" in lines[0]
    assert read_csv(str(out / "results.csv"))["time"][-1] == FAULT_AT
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is False and "step timeout" in metrics["error"]
    assert metrics["stop_time_s"] == FAULT_AT
    assert list(tmp.iterdir()) == []


BAD_IMU = {
    "sleep": "time.sleep(1e6)",
    "segv": "ctypes.string_at(0)",
    "exit": "raise SystemExit('leaving at 100% of patience')",
}


@pytest.fixture(scope="module")
def faulty(sources: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Archives of the scenario whose IMU FMU misbehaves from FAULT_AT on, by how."""
    root = tmp_path_factory.mktemp("faulty")
    good = build_fmus(workspace.fmu_dir())
    out = {}
    for how, body in BAD_IMU.items():
        src = temp_copy_of_sources()
        try:
            f = src / "components" / "sensors.py"
            f.write_text(
                f.read_text()
                + textwrap.dedent(
                    f"""

                    import ctypes, time
                    _good_imu_step = Imu.do_step
                    def _bad_imu_step(self, t, h):
                        if t >= {FAULT_AT}:
                            {body}
                        return _good_imu_step(self, t, h)
                    Imu.do_step = _bad_imu_step
                    """
                )
            )
            fmus = root / how
            fmus.mkdir()
            for path in good.values():
                shutil.copy(path, fmus / path.name)
            bad = build_fmus(root / f"{how}-build", ["Imu"], source_root=src)["Imu"]
            shutil.copy(bad, fmus / "Imu.fmu")
        finally:
            shutil.rmtree(src)
        out[how] = pack(sources, root / f"{how}.ssp", fmus)
    return out


def _run(
    archive: Path, tmp_path: Path, *extra: str
) -> tuple[subprocess.CompletedProcess[str], Path]:
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    cmd = [sys.executable, "-m", "capsule_cosim.harness.cli.main", "run", str(archive)]
    cmd += ["--out", str(out), "--no-plot", "--stop-time", "2", *extra]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, env=dict(os.environ, TMPDIR=str(tmp))
    )
    return proc, out


@pytest.mark.slow
@pytest.mark.parametrize(
    ("how", "isolate", "needle"),
    [
        ("sleep", False, "its step did not return within 2 s of wall time (step timeout)"),
        (
            "sleep",
            True,
            "no answer within 2 s of wall time (step timeout); its process was stopped",
        ),
        ("segv", True, "its process died with SIGSEGV"),
        ("exit", False, "SystemExit: leaving at 100% of patience"),
        ("exit", True, "SystemExit: leaving at 100% of patience"),
    ],
)
def test_a_misbehaving_fmu_stops_the_run_with_its_name_and_time(
    how: str, isolate: bool, needle: str, faulty: dict[str, Path], tmp_path: Path
) -> None:
    extra = ["--step-timeout", "2", *(["--isolate"] if isolate else [])]
    proc, out = _run(faulty[how], tmp_path, *extra)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr
    assert lines[-1].startswith("capsule-cosim run: error: component imu failed at t = 0.500000 s")
    assert needle in lines[-1]
    t = read_csv(str(out / "results.csv"))["time"]
    assert t[-1] == FAULT_AT and np.allclose(np.diff(t), 1e-3)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is False and metrics["stop_time_s"] == FAULT_AT
    assert list((tmp_path / "tmp").iterdir()) == []


@pytest.mark.slow
def test_a_segfault_in_process_keeps_the_streamed_rows(
    faulty: dict[str, Path], tmp_path: Path
) -> None:
    proc, out = _run(faulty["segv"], tmp_path)
    assert proc.returncode == -signal.SIGSEGV
    t = read_csv(str(out / "results.csv"))["time"]
    assert FAULT_AT - 0.5 <= t[-1] <= FAULT_AT and np.allclose(np.diff(t), 1e-3)


@pytest.mark.slow
def test_isolated_fmus_give_the_same_trajectory(sources: Path, tmp_path: Path) -> None:
    fmus = build_fmus(workspace.fmu_dir())
    archive = pack(sources, tmp_path / f"{NAME}.ssp", next(iter(fmus.values())).parent)
    plain = run_loaded(load_scenario(archive), "fmu", Fraction(1))
    loaded = load_scenario(archive)
    isolated = run_loaded(loaded, "fmu", Fraction(1), isolate=True)
    assert plain.error is None and isolated.error is None
    assert plain.data.keys() == isolated.data.keys() and "plant.theta" in plain.data
    assert plain.data["time"].size and plain.data["time"][-1] == pytest.approx(1.0)  # all of it
    for key, values in plain.data.items():
        assert np.array_equal(values, isolated.data[key]), key


def test_an_isolated_fmu_that_cannot_start_is_named(tmp_path: Path) -> None:
    fmus = build_fmus(workspace.fmu_dir())
    broken = tmp_path / "CurrentDriver.fmu"
    binary = "binaries/linux64/CurrentDriver.so"
    with zipfile.ZipFile(fmus["CurrentDriver"]) as src, zipfile.ZipFile(broken, "w") as dst:
        for info in src.infolist():
            data = b"\x7fELF" + bytes(60) if info.filename == binary else src.read(info)
            dst.writestr(info, data)
    slave = ProcessSlave("driver", broken, timeout_s=5)
    try:
        with pytest.raises(
            RuntimeError, match=r"component driver failed during set-up: .*cannot be loaded"
        ):
            slave.setup({}, 0.0)
    finally:
        slave.terminate()
    assert slave.pid is None


def test_a_hung_step_in_a_worker_thread_is_stopped_and_named(
    sources: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sweep's cell runs in a Dask worker's thread, where no signal handler runs: the
    watchdog still ends a step stuck in Python code."""
    imu = COMPONENTS["Imu"].block
    step = imu.do_step
    release = threading.Event()

    def hang(self: object, t: float, h: float) -> None:
        while t >= FAULT_AT and not release.is_set():
            pass
        step(self, t, h)  # type: ignore[arg-type]

    monkeypatch.setattr(imu, "do_step", hang)
    loaded = load_scenario(sources, backend="inprocess")
    out: list[RunResult] = []
    runner = threading.Thread(
        target=lambda: out.append(
            run_loaded(loaded, "inprocess", Fraction(1), step_timeout=0.5, keep=False)
        )
    )
    runner.start()
    runner.join(15.0)
    ended = not runner.is_alive()
    release.set()  # if it did not end, let the spinning step go
    runner.join()
    loaded.cleanup()
    assert ended, "the hung step was not stopped"
    r = out[0]
    assert r.error is not None and r.error.component == "imu" and r.error.time == FAULT_AT
    assert "within 0.5 s of wall time (step timeout)" in str(r.error)


def test_a_second_signal_kills_an_isolated_child_at_once() -> None:
    """Left mid-call by an exception (a second Ctrl-C), the master kills the child,
    which may be hung, instead of asking it to terminate and waiting for it."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])

    class Interrupting:
        def send(self, msg: Any) -> None: ...
        def poll(self, timeout: float) -> bool:
            raise KeyboardInterrupt

        def close(self) -> None: ...

    slave = ProcessSlave.__new__(ProcessSlave)
    slave.name, slave._t = "controller", 2.0
    slave._conn, slave._proc = Interrupting(), child  # type: ignore[assignment]
    t0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            slave._call(("step", None, 2.0, 0.02), 30.0)
        assert child.wait(2.0) == -signal.SIGKILL
        assert time.monotonic() - t0 < 2.0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def test_a_second_signal_inside_an_fmus_step_is_an_interruption(
    sources: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The FMU turns the exception the second signal raises in its step into its own
    failure; the run reports the interruption (exit 130) with what ran, not a failure
    of the component."""
    imu = COMPONENTS["Imu"].block
    step = imu.do_step

    def interrupted(self: object, t: float, h: float) -> None:
        if t >= FAULT_AT:
            signal.raise_signal(signal.SIGINT)  # the first: a request
            try:
                signal.raise_signal(signal.SIGINT)  # the second raises inside the step
            except KeyboardInterrupt as exc:
                raise SlaveError("imu", t, f"Fatal py exception: {exc!r}") from None
        step(self, t, h)  # type: ignore[arg-type]

    monkeypatch.setattr(imu, "do_step", interrupted)
    out = tmp_path / "o"
    argv = ["run", str(sources), "--backend", "inprocess", "--stop-time", "1", "--out", str(out)]
    assert main([*argv, "--no-plot"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted at t = 0.500 s (SIGINT received)" in err[0], err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is False and metrics["error"] is None
    assert metrics["stopped"].endswith("SIGINT received")
    assert read_csv(str(out / "results.csv"))["time"][-1] == FAULT_AT


def test_an_isolated_fmu_takes_a_step_timeout_longer_than_one_wait() -> None:
    """A step timeout past the longest single wait of a connection (2^31 ms, about 24.8
    days; ``--step-timeout 1e7`` to wait for ever, say) is waited in slices."""
    fmus = build_fmus(workspace.fmu_dir())
    slave = ProcessSlave("driver", fmus["CurrentDriver"], timeout_s=1e7)
    try:
        slave.setup({}, 0.0)
        slave.bind(["u1"], ["i1"])
        slave.set_inputs([0.5])
        slave.do_step(0.0, 0.001)
        (current,) = slave.get_outputs()
        assert 0.0 < current < 0.5
    finally:
        slave.terminate()
    assert slave.pid is None
