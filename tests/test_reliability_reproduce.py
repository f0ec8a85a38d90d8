"""The reproduction's worker processes: a lost worker is one line, an ended parent
leaves no worker behind, a Ctrl-C while they start reaches the parent alone; an
interrupted reproduction keeps the report of what finished and says so in one line."""

from __future__ import annotations

import contextlib
import io
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest

from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.paper import reproduce as reproduce_module
from capsule_cosim.harness.paper.document import FIGURES, OUTPUT_FILES, Settings, build_document
from capsule_cosim.harness.paper.report import Code, Paragraph
from capsule_cosim.harness.run.control import Interrupted


def die(*args: object) -> None:
    """A scenario whose worker process is killed (run in a worker, imported by name)."""
    os._exit(9)


def blocked_signals() -> set[int]:
    """The signals blocked in this process's main thread (run in a child)."""
    return {int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, [])}


def echo(name: str, *args: object) -> str:
    """A scenario that returns its name (run in a worker, imported by name)."""
    return name


def test_a_worker_that_dies_is_one_line_naming_a_scenario(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(reproduce_module, "run_scenario", die)
    sources = {"onoff_0to30": tmp_path / "a.ssp", "onoff_90to30": tmp_path / "b.ssp"}
    with pytest.raises(UserError, match=r"scenario onoff_\w+ .*worker process ended") as exc:
        reproduce_module.run_all(sources, "inprocess", None, jobs=2)
    assert "\n" not in str(exc.value)


ORPHAN = """
import os, sys, time
from concurrent.futures import ProcessPoolExecutor
import multiprocessing
from capsule_cosim.harness.paper.worker import init_worker

pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                           initializer=init_worker, initargs=(None,))
pool.submit(time.sleep, 600)
while not pool._processes:
    time.sleep(0.01)
with open(sys.argv[1], "w") as fh:
    print(*pool._processes, file=fh)
os._exit(0)  # the parent is gone without a word, as after SIGKILL
"""


def alive(pid: int) -> bool:
    """Is process ``pid`` running (a zombie is not)?"""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_worker_whose_parent_is_gone_ends_itself(tmp_path: Path) -> None:
    listed = tmp_path / "workers.txt"
    subprocess.run(
        [sys.executable, "-c", ORPHAN, str(listed)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        timeout=120,
        check=True,
    )
    pids = [int(p) for p in listed.read_text().split()]
    assert pids
    deadline = time.monotonic() + 30.0
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [p for p in pids if alive(p)]
    for p in left:  # never leave one behind, even when the check fails
        os.kill(p, 9)
    assert not left


def test_a_ctrl_c_while_the_workers_start_reaches_the_parent_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C reaches the terminal's whole group; a worker still starting up (before its
    initializer ignores SIGINT) neither dies of it nor prints a traceback."""
    monkeypatch.setattr(reproduce_module, "run_scenario", echo)
    real_wait = reproduce_module.wait
    signalled: list[int] = []

    def ctrl_c_then_wait(*args: Any, **kwargs: Any) -> Any:
        if not signalled:  # at once after the submits: the workers are starting
            for child in multiprocessing.active_children():
                os.kill(child.pid or 0, signal.SIGINT)
                signalled.append(child.pid or 0)
        return real_wait(*args, **kwargs)

    monkeypatch.setattr(reproduce_module, "wait", ctrl_c_then_wait)
    sources = {"onoff_0to30": tmp_path / "a.ssp", "onoff_90to30": tmp_path / "b.ssp"}
    runs = reproduce_module.run_all(sources, "inprocess", None, jobs=2)  # type: ignore[arg-type]
    assert signalled
    assert runs == {n: n for n in sources}


def test_an_interrupted_reproduction_keeps_the_report_of_what_finished(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGTERM after two scenarios: their report is written, the claims that need the
    others are inconclusive, and one line says so (exit 143)."""
    real = reproduce_module.run_scenario
    ran: list[str] = []

    def two_then_sigterm(name: str, *args: Any) -> Any:
        if len(ran) == 2:
            raise Interrupted(signal.SIGTERM)
        ran.append(name)
        return real(name, *args)

    monkeypatch.setattr(reproduce_module, "run_scenario", two_then_sigterm)
    out = tmp_path / "report"
    argv = ["reproduce", "--backend", "inprocess", "--jobs", "1", "--stop-time", "2"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main([*argv, "--out", str(out)])
    assert code == 143
    assert err.getvalue().count("\n") == 1, err.getvalue()
    assert err.getvalue().startswith(
        f"capsule-cosim reproduce: interrupted; the report of the 2 of 8 scenarios that "
        f"finished written to {out} (not run: "
    )
    # every file reproduce checks in --out before it writes, and no other
    assert {p.name for p in out.iterdir()} == {*OUTPUT_FILES, *FIGURES.values()}
    metrics = json.loads((out / "metrics.json").read_text())
    assert [m["scenario"] for m in metrics] == ran
    claims = {c["id"]: c for c in json.loads((out / "claims.json").read_text())}
    assert claims["mpc_cam30_about_4s"]["status"] == "inconclusive"
    assert "not run" in claims["mpc_cam30_about_4s"]["notes"][0]
    assert "Interrupted: 2 of 8 scenarios finished" in (out / "README.md").read_text()


def test_an_interruption_before_any_scenario_finished_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Nothing finished: no report, and the line says so."""

    def sigint(*args: Any) -> Any:
        raise Interrupted(signal.SIGINT)

    monkeypatch.setattr(reproduce_module, "run_scenario", sigint)
    out = tmp_path / "report"
    with pytest.raises(Interrupted) as exc:
        reproduce_module.reproduce(
            out, backend="inprocess", jobs=1, stop_time=Fraction(2), show_progress=False
        )
    assert exc.value.signum == signal.SIGINT
    assert exc.value.detail == "no scenario had finished, no report written"
    assert not (out / "metrics.json").exists()


def test_the_regenerate_command_of_a_native_report_is_native() -> None:
    """The report's "Regenerate with" command runs what the report ran: --native too."""

    def command(native: bool) -> str:
        settings = Settings("fmu", 20.0, 2, 1.0, native=native)
        blocks = build_document([], [], settings)
        codes = [
            p.text
            for b in blocks
            if isinstance(b, Paragraph)
            for p in b.parts
            if isinstance(p, Code) and p.text.startswith("capsule-cosim reproduce")
        ]
        assert len(codes) == 1
        return codes[0]

    assert command(True).endswith(" --native")
    assert "--native" not in command(False)


def test_the_projection_counts_one_worker_per_scenario_at_most() -> None:
    """--jobs beyond the eight scenarios adds no worker: the projection is refused alike."""
    for jobs in (8, 1000):
        with pytest.raises(UserError, match=r"h of wall time on 8 worker\(s\); add --yes"):
            reproduce_module.check_stop_time(Fraction(10**7), "inprocess", jobs, False)


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_workers_start_with_sigint_blocked_and_the_parent_keeps_its_mask(method: str) -> None:
    """The pools of reproduce (fork) and robustness (spawn) start their workers inside
    ``workers_starting``: a worker's interpreter starts with SIGINT blocked, and the
    parent's mask is as it was after."""
    from concurrent.futures import ProcessPoolExecutor

    from capsule_cosim.harness.paper.worker import workers_starting

    before = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    ctx = multiprocessing.get_context(method)
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        with workers_starting():
            future = pool.submit(blocked_signals)
        assert int(signal.SIGINT) in future.result()
    assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == before
    assert int(signal.SIGINT) not in {int(s) for s in before}
