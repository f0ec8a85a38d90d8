"""Ending a run that a component holds: a hung step in a worker thread, a second signal."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest
from fmpy.util import read_csv

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.master import ProcessSlave, SlaveError
from capsule_cosim.harness.run.assemble import RunResult, run_loaded
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import load_scenario, write_sources

NAME = "mpc_cam30_0to30"
FAULT_AT = 0.5
"""Simulated time from which the faulty IMU misbehaves, s."""


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("process_faults") / NAME
    write_sources(paper_scenario(NAME), d)
    return d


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
