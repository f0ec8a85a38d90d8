"""Regression tests of the pythonfmu pitfalls: errors, %, private modules, clean exit."""

from __future__ import annotations

import importlib
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from test_fmu_support import NEEDS_PEER, FmuRun, built_fmus, temp_copy_of_sources

from capsule_cosim.fmus.capsule_fmu_adapter import escape_log
from capsule_cosim.harness.fmu.build import build_fmus
from capsule_cosim.harness.fmu.native import compiler
from capsule_cosim.harness.master.fmu_slave import FmuSlave
from capsule_cosim.harness.master.slaves import SlaveError

H = 1e-3
NASTY = "load 100% %n %s %d"
BOOM_AT_IMPORT = "CAPSULE_COSIM_TEST_BOOM_AT_IMPORT"
needs_cc = pytest.mark.skipif(
    compiler() is None, reason="no C compiler: the binary is pythonfmu's loader alone"
)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return built_fmus(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def boom_driver(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CurrentDriver FMU from a modified source copy whose step raises on u1 == 13, and
    whose components fail to import where the environment names :data:`BOOM_AT_IMPORT`."""
    src = temp_copy_of_sources()
    try:
        driver = src / "components" / "driver.py"
        driver.write_text(
            driver.read_text()
            + textwrap.dedent(
                f"""

                _orig_step = CurrentDriver._step


                def _boom(self, t, h):
                    if self.u["u1"] == 13.0:
                        raise RuntimeError({NASTY!r})
                    _orig_step(self, t, h)


                CurrentDriver._step = _boom

                if __import__("os").environ.get({BOOM_AT_IMPORT!r}):
                    raise RuntimeError({NASTY!r})
                """
            )
        )
        out = tmp_path_factory.mktemp("boom")
        return build_fmus(out, ["CurrentDriver"], source_root=src)["CurrentDriver"]
    finally:
        shutil.rmtree(src)


def test_escape_log() -> None:
    assert escape_log("100% %n") == "100%% %%n"


@pytest.mark.parametrize("name", ["CapsulePlant", "Ekf", "MpcController", "Camera"])
def test_nan_input_gives_logged_error_and_clean_terminate(fmus: dict[str, Path], name: str) -> None:
    log: list[tuple[int, str]] = []
    run = FmuRun(fmus[name], log=log)
    first = run.names("input")[0]
    assert run.step(0.0, H) == 0
    run.set(first, math.nan)
    assert run.step(H, H) == 2  # fmi2Discard, never fatal
    assert run.step(2 * H, H) == 2  # a failed instance refuses further steps
    errors = [m for s, m in log if s == 3]
    assert any("not finite" in m and first in m for m in errors), log
    # the refused step names the earlier failure without repeating its text
    assert errors[-1].endswith("not stepped, instance failed before this step"), log
    assert sum("not finite" in m for m in errors) == 1, log
    assert all(math.isfinite(v) for v in run.outputs().values())
    run.close()  # terminate + free succeed


def test_exception_with_percent_is_logged_verbatim(boom_driver: Path) -> None:
    log: list[tuple[int, str]] = []
    run = FmuRun(boom_driver, log=log)
    run.set("u1", 0.5)
    assert run.step(0.0, H) == 0
    run.set("u1", 13.0)
    assert run.step(H, H) == 2
    # FMI log messages are printf formats (the importer formats them): every % doubled.
    errors = [m for s, m in log if s == 3 and "RuntimeError" in m]
    assert errors, log
    assert all("%" not in m.replace("%%", "") for m in errors)
    assert any(NASTY in m.replace("%%", "%") for m in errors)
    run.close()


@pytest.fixture(scope="module")
def bare(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """CurrentDriver and CameraOnlyEstimator built as where no C compiler is installed:
    pythonfmu's loader alone is the binary."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CC", "no-such-cc-for-this-test")
        out = tmp_path_factory.mktemp("bare")
        return build_fmus(out, ["CurrentDriver", "CameraOnlyEstimator"])


TAU_C = "CurrentDriver initialization: ValueError: DriverParams.tau_c = -1.0 s is out of range"
"""The start of the message refusing tau_c = -1."""


FAILED_INSTANTIATE = """
import json
import os
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
log = []
callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(lambda e, n, s, c, m: log.append([s, m.decode()]))
callbacks.allocateMemory = defaultCallbacks.allocateMemory
callbacks.freeMemory = defaultCallbacks.freeMemory
md = read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1], unzipdir=sys.argv[2]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="p")
try:
    fmu.instantiate(callbacks=callbacks, loggingOn=False)
except Exception as exc:
    print(json.dumps([str(exc), log]))
sys.stdout.flush()
os._exit(0)
"""


@needs_cc
def test_pythonfmus_message_quoting_python_text_reaches_the_host_escaped(
    boom_driver: Path, tmp_path: Path
) -> None:
    # pythonfmu's own message on an exception escaping the slave quotes the exception's
    # text, its % as they are: the binary passes it on, with logging off, as a format
    # that prints that text.
    proc = subprocess.run(
        [sys.executable, "-c", FAILED_INSTANTIATE, str(boom_driver), str(tmp_path / "fmu")],
        env={**os.environ, BOOM_AT_IMPORT: "1"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    failure, log = json.loads(proc.stdout)
    assert "instantiate" in failure
    (fatal,) = [m for s, m in log if s == 4]
    assert "%" not in fatal.replace("%%", ""), fatal
    assert f"RuntimeError({NASTY!r})" in fatal.replace("%%", "%"), fatal


@needs_cc
def test_invalid_parameter_fails_exit_initialization_with_an_error_not_fatal(
    fmus: dict[str, Path], tmp_path: Path
) -> None:
    # loggingOn false: the refusal reaches the logger all the same
    path = fmus["CurrentDriver"]
    md = read_model_description(str(path))
    log: list[tuple[int, str]] = []

    def logger(env: Any, name: bytes, status: int, category: bytes, msg: bytes) -> None:
        log.append((int(status), msg.decode()))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(path), unzipdir=str(tmp_path / "fmu")),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="driver",
    )
    fmu.instantiate(callbacks=callbacks, loggingOn=False)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    (tau_c,) = [v.valueReference for v in md.modelVariables if v.name == "tau_c"]
    fmu.setReal([tau_c], [-1.0])
    with pytest.raises(FMICallException) as refused:
        fmu.exitInitializationMode()
    assert (refused.value.function, refused.value.status) == ("fmi2ExitInitializationMode", 3)
    assert fmu.dll.fmi2DoStep(fmu.component, 0.0, H, 1) == 3  # not in Step Mode
    assert [s for s, _ in log] == [3, 3], log
    assert log[0][1].startswith(TAU_C), log
    assert log[1][1] == "CurrentDriver: fmi2DoStep before initialization or after termination"
    fmu.freeInstance()


def test_without_the_binary_an_invalid_parameter_is_logged_and_the_step_discarded(
    bare: dict[str, Path],
) -> None:
    log: list[tuple[int, str]] = []
    run = FmuRun(bare["CurrentDriver"], params={"tau_c": -1.0}, log=log)  # fmi2OK
    assert run.step(0.0, H) == 2
    assert any(s == 3 and m.startswith(TAU_C) for s, m in log), log
    run.close()


def test_the_master_names_a_refused_value_alike_with_and_without_the_binary(
    fmus: dict[str, Path], bare: dict[str, Path], tmp_path: Path
) -> None:
    def refusals(built: dict[str, Path], where: Path) -> tuple[str, str, float, float]:
        driver = FmuSlave("driver", built["CurrentDriver"], where)
        with pytest.raises(SlaveError) as initialisation:
            driver.setup({"tau_c": -1.0}, 0.0)
        driver.terminate()
        estimator = FmuSlave("estimator", built["CameraOnlyEstimator"], where)
        estimator.setup({}, 0.0)
        before = estimator.get_value("notch_hz")
        with pytest.raises(SlaveError) as tuned:
            estimator.set_value("notch_hz", -1.0)
        after = estimator.get_value("notch_hz")
        estimator.terminate()
        return str(initialisation.value), str(tuned.value), before, after

    ours = refusals(fmus, tmp_path / "ours")
    assert refusals(bare, tmp_path / "bare") == ours
    assert ours[0].startswith(
        "component driver failed during set-up: initialisation: the FMU logged an error; "
        f"FMU log: {TAU_C}"
    )
    assert ours[1] == (
        "component estimator failed at t = 0.000000 s: setting notch_hz: the FMU logged an "
        "error; FMU log: CameraOnlyEstimator: CameraOnlyParams.notch_hz = -1.0 Hz is out of "
        "range: accepted >= 0.0"
    )
    assert ours[2] == ours[3] != -1.0  # the old value kept


def test_fmus_never_share_a_components_copy(
    fmus: dict[str, Path], boom_driver: Path, tmp_path: Path
) -> None:
    """Two builds of the same FMU from different sources, loaded together, plus the host.

    Same model identifier and script name: each must run its own code. A host package
    that happens to be called ``components`` is left untouched, and so is the host's
    ``capsule_cosim.components``.
    """
    import capsule_cosim.components.driver as own_driver

    (tmp_path / "components").mkdir()
    (tmp_path / "components" / "__init__.py").write_text("")
    (tmp_path / "components" / "driver.py").write_text("HOST = True\n")
    sys.path.insert(0, str(tmp_path))
    try:
        host_driver = importlib.import_module("components.driver")
    finally:
        sys.path.remove(str(tmp_path))
    host = {n: m for n, m in sys.modules.items() if n.split(".")[0] == "components"}
    good = FmuRun(fmus["CurrentDriver"])
    bad = FmuRun(boom_driver)
    try:
        for run in (good, bad):
            run.set("u1", 13.0)
        assert good.step(0.0, H) == 0
        assert bad.step(0.0, H) == 2
        assert good.get("i1") > 0.0
    finally:
        good.close()
        bad.close()
    assert {n: m for n, m in sys.modules.items() if n.split(".")[0] == "components"} == host
    assert sys.modules["components.driver"] is host_driver and host_driver.HOST
    assert not hasattr(own_driver, "_boom")
    for name in host:
        del sys.modules[name]


def test_reloading_a_reextracted_fmu_works(fmus: dict[str, Path]) -> None:
    """A second extraction after the first folder was deleted loads its own copy."""
    for _ in range(3):
        run = FmuRun(fmus["CapsulePlant"], params={"theta0": 0.5})
        assert run.step(0.0, H) == 0
        assert run.get("theta") == pytest.approx(0.5, abs=0.01)
        run.close()


ALL_IN_ONE = """
import os
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
runs = []
for path in sys.argv[1:]:
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="p")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    runs.append(fmu)
for k in range(10):
    for fmu in runs:
        fmu.doStep(k * 1e-3, 1e-3)
for fmu in runs:
    fmu.terminate()
    fmu.freeInstance()
print("ok")
sys.stdout.flush()
# Recommended master exit: skip the C++ static destructors of the pythonfmu binaries,
# which abort a few percent of plain interpreter exits ("corrupted double-linked list").
os._exit(0)
"""


@pytest.mark.slow
@pytest.mark.long
def test_all_fmus_in_one_process_exit_cleanly_20_times(fmus: dict[str, Path]) -> None:
    paths = [str(p) for n, p in fmus.items() if n not in NEEDS_PEER]

    def one(_: int) -> tuple[int, str]:
        proc = subprocess.run(
            [sys.executable, "-c", ALL_IN_ONE, *paths],
            capture_output=True,
            text=True,
            timeout=120,
        )
        return proc.returncode, proc.stderr[-500:]

    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(one, range(20)))
    bad = [(i, rc, err) for i, (rc, err) in enumerate(results) if rc != 0]
    assert not bad, f"{len(bad)} of 20 processes failed: {bad[:3]}"
    assert time.perf_counter() - t0 < 300
