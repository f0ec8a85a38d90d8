"""A Python host's exit after a Python FMU, under valgrind's memcheck: no access to freed
heap from the FMU's loader library.

pythonfmu's loader resets its static interpreter pointer a second time from its library
destructor, after the pointer's own destructor freed the control block; the FMU registers
the loader's teardown to run first (``fmus/capsule_fmu_host.py``). The run is slow under
memcheck (about 20 s), so it runs in ``make test-long``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from capsule_cosim.harness.fmu.build import build_fmus

pytestmark = [
    pytest.mark.slow,
    pytest.mark.long,
    pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed"),
]

HOST = """
import sys
from fmpy import simulate_fmu
result = simulate_fmu(sys.argv[1], stop_time=0.01, output_interval=0.005)
print(len(result))
"""


def _errors_in(report: str, library: str) -> list[str]:
    """valgrind's error blocks (blank-line separated) with a frame in ``library``."""
    blocks = re.split(r"\n==\d+== \n", report)
    return [
        b for b in blocks if re.search(r"(Invalid|uninitialised|Mismatched)", b) and library in b
    ]


def test_python_host_exits_without_touching_freed_heap(tmp_path: Path) -> None:
    fmu = build_fmus(tmp_path / "fmus", names=["Imu"])["Imu"]
    env = dict(os.environ, PYTHONMALLOC="malloc", OPENBLAS_NUM_THREADS="1")
    run = subprocess.run(
        ["valgrind", "--error-exitcode=0", sys.executable, "-c", HOST, str(fmu)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["3"]
    assert "ERROR SUMMARY" in run.stderr  # memcheck ran to the end
    bad = _errors_in(run.stderr, "/binaries/linux64/")  # the FMU binary or pythonfmu's loader
    assert bad == [], bad[0]
