"""Regression tests of the pythonfmu pitfalls: errors, %, private modules, clean exit."""

from __future__ import annotations

import importlib
import math
import shutil
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from test_fmu_support import NEEDS_PEER, FmuRun, built_fmus, temp_copy_of_sources

from capsule_cosim.fmus.capsule_fmu_adapter import escape_log
from capsule_cosim.harness.fmu.build import build_fmus

H = 1e-3
NASTY = "load 100% %n %s %d"


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return built_fmus(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def boom_driver(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CurrentDriver FMU from a modified source copy whose step raises on u1 == 13."""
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


def test_invalid_parameter_is_an_error_not_fatal(fmus: dict[str, Path]) -> None:
    log: list[tuple[int, str]] = []
    run = FmuRun(fmus["CurrentDriver"], params={"tau_c": -1.0}, log=log)
    assert run.step(0.0, H) == 2
    assert any(s == 3 and "tau_c" in m for s, m in log), log
    run.close()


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
