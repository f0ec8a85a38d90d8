"""The pythonfmu adapter: no memory kept per instance, exception texts that reach the user."""

from __future__ import annotations

import gc
import math
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from test_fmu_support import FmuRun, temp_copy_of_sources

from capsule_cosim.harness import workspace
from capsule_cosim.harness.fmu.build import build_fmus
from capsule_cosim.harness.master import FmuSlave, SlaveError

CYCLES = """
import os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path, n = sys.argv[1], int(sys.argv[2])
md = read_model_description(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cycle")
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
def cycle():
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
    fmu.terminate()
    fmu.freeInstance()
# Warm-up: caches, the private components copy, and the allocator's heap, which grows
# in steps of about 1 MB through the first few hundred cycles whatever the code (a
# steady leak shows after it; measured after 50 cycles the step fell inside the window).
for _ in range(500):
    cycle()
before = rss()
for _ in range(n):
    cycle()
print(rss() - before)
sys.stdout.flush()
os._exit(0)
"""


@pytest.fixture(scope="module")
def fmus() -> dict[str, Path]:
    return build_fmus(workspace.fmu_dir())


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    # the MPC's 500 set-ups take about 26 s of CPU: a whole-system check (make test-long)
    ["CurrentDriver", pytest.param("MpcController", marks=pytest.mark.long)],
)
def test_500_instantiate_free_cycles_grow_rss_by_less_than_2_mb(
    name: str, fmus: dict[str, Path]
) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", CYCLES, str(fmus[name]), "500"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    growth = int(proc.stdout.strip())
    assert growth < 2 * 2**20, f"{name}: RSS grew {growth / 2**20:.2f} MiB over 500 cycles"


def _slave_classes(name: str) -> int:
    gc.collect()
    return sum(1 for o in gc.get_objects() if isinstance(o, type) and o.__name__ == name)


def test_instances_leave_no_class_and_no_search_path_behind(fmus: dict[str, Path]) -> None:
    """pythonfmu runs the slave script again on every instantiate: it defines no new class
    and adds the resources folder to ``sys.path`` once, and a freed instance is gone at
    once (no reference cycle waits for the garbage collector)."""
    runs = [FmuRun(fmus["CurrentDriver"])]
    resources = str(Path(runs[0].unzip) / "resources")
    classes = _slave_classes("CurrentDriver")
    runs[0].fmu.freeInstance()
    for _ in range(5):
        runs[0].fmu.instantiate()
        runs[0].fmu.freeInstance()
    assert _slave_classes("CurrentDriver") == classes
    assert sys.path.count(resources) == 1
    gc.collect()
    gc.disable()
    gc.set_debug(gc.DEBUG_SAVEALL)
    try:
        runs[0].fmu.instantiate()
        runs[0].fmu.setupExperiment(startTime=0.0)
        runs[0].fmu.enterInitializationMode()
        runs[0].fmu.exitInitializationMode()
        runs[0].fmu.freeInstance()
        gc.collect()
        left = {type(o).__name__ for o in gc.garbage}
    finally:
        gc.set_debug(0)
        gc.garbage.clear()
        gc.enable()
    assert not left & {"CurrentDriver", "SlaveState", "DriverParams"}  # freed at once
    shutil.rmtree(runs[0].unzip, ignore_errors=True)
    sys.path.remove(resources)


@pytest.fixture(scope="module")
def raising_driver(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CurrentDriver FMU whose step raises with a % in its text once u1 is 13."""
    src = temp_copy_of_sources()
    try:
        driver = src / "components" / "driver.py"
        driver.write_text(
            driver.read_text()
            + textwrap.dedent(
                """

                _plain_step = CurrentDriver.do_step


                def _raising_step(self, t, h):
                    if self.u["u1"] == 13.0:
                        raise RuntimeError("coil at 100% duty, %d %s")
                    _plain_step(self, t, h)


                CurrentDriver.do_step = _raising_step
                """
            )
        )
        out = tmp_path_factory.mktemp("raising")
        return build_fmus(out, ["CurrentDriver"], source_root=src)["CurrentDriver"]
    finally:
        shutil.rmtree(src)


def test_an_fmu_exception_text_reaches_the_master_message(
    raising_driver: Path, tmp_path: Path
) -> None:
    slave = FmuSlave("driver", raising_driver, tmp_path)
    try:
        slave.setup({}, 0.0)
        slave.bind(["u1"], ["i1"])
        slave.set_inputs([0.5])
        slave.do_step(0.0, 1e-3)
        assert math.isfinite(slave.get_outputs()[0])
        slave.set_inputs([13.0])
        with pytest.raises(SlaveError) as err:
            slave.do_step(1e-3, 1e-3)
    finally:
        slave.terminate()
    message = str(err.value)
    assert message.startswith("component driver failed at t = 0.001000 s: fmi2DoStep")
    assert "RuntimeError: coil at 100% duty, %d %s" in message  # verbatim, % and all
    assert "logged nothing" not in message and "\n" not in message
