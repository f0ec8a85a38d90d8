"""The reproduction's worker processes: a lost worker is one line, an ended parent
leaves no worker behind."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.paper import reproduce as reproduce_module


def die(*args: object) -> None:
    """A scenario whose worker process is killed (run in a worker, imported by name)."""
    os._exit(9)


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
