"""The Python FMUs in a C host, set up as docs/interface.md says: a clean exit, every time.

The host (``tests/c_host/host.c``) preloads nothing: each run gets this interpreter's
site-packages through ``PYTHONPATH`` and nothing else (the FMU's binary loads
libpython3.11), runs 2 s with a fixed input, frees the instance, closes the library and
returns from ``main``. Each FMU runs in ten fresh processes, two at a time.
"""

from __future__ import annotations

import functools
import json
import os
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.model_description import ScalarVariable
from test_fmu_support import FmuRun, built_fmus

from capsule_cosim.components.labview import LinkParams
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.fmus import capsule_fmu_host
from capsule_cosim.fmus.capsule_fmu_host import BUILD_RECORD, DEPENDENCIES, missing_dependency
from capsule_cosim.harness.fmu.build import SCRIPTS
from capsule_cosim.harness.fmu.hosts import (
    compile_host,
    libpython,
    native_host_env,
    python_host_env,
    site_packages,
)
from capsule_cosim.harness.fmu.native import compiler
from capsule_cosim.harness.fmu.python_loader import PYTHONFMU_LOADER, compile_loader
from capsule_cosim.harness.link.peer import PeerServer, controller_handler

HOST_SOURCE = Path(__file__).with_name("c_host") / "host.c"
LIBPYTHON = libpython()
SITE_PACKAGES = site_packages()
H, STOP, RUNS = 1e-3, 2.0, 10

needs_cc = pytest.mark.skipif(
    compiler() is None, reason="no C compiler (cc) to build tests/c_host/host.c"
)

INPUTS: dict[str, dict[str, float]] = {
    "CapsulePlant": {"i1": 0.6, "i3": 0.6},
    "CurrentDriver": {"u1": 0.5, "u2": -2.0},
    "Imu": {"omega": 0.1, "f_x": 1.0, "f_z": 9.5},
    "Camera": {"theta": 0.3},
    "Ekf": {"gyro": 0.05, "acc_x": 1.0, "acc_z": 9.5, "theta_cam": 0.3},
    "CameraOnlyEstimator": {"gyro": 0.05, "acc_x": 1.0, "acc_z": 9.5, "theta_cam": 0.3},
    "MpcController": {"theta_ref": 0.5, "theta_hat": 0.2},
    "OnOffController": {"theta_ref": 0.5, "theta_hat": 0.2},
    "LabviewLink": {"theta_ref": 0.5, "theta_hat": 0.2},
}
"""A fixed Real input per Python FMU (every FMU the build makes, see the first test)."""


def host_env(pythonpath: str, preload: bool = False) -> dict[str, str]:
    """This environment without Python or loader settings, then the documented one."""
    return python_host_env(pythonpath, preload=preload)


def real_outputs(folder: Path) -> list[ScalarVariable]:
    """The Real outputs of the extracted FMU ``folder`` (FMPy's model variables)."""
    md = read_model_description(str(folder))
    return [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def c_host_args(host: Path, folder: Path, name: str, **params: float) -> list[str]:
    """The host's command line for the extracted FMU ``folder``: every Real output printed,
    ``params`` (Integer parameters) and the fixed inputs of :data:`INPUTS` set."""
    md = read_model_description(str(folder))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = [str(host), str(folder), name, md.guid, str(STOP), str(H)]
    for v in real_outputs(folder):
        args += ["-o", str(v.valueReference)]
    args += [a for p, value in params.items() for a in ("-i", f"{vr[p]}={value:.0f}")]
    args += [f"{vr[p]}={value!r}" for p, value in INPUTS[name].items()]
    return args


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("host") / "host"
    return compile_host(HOST_SOURCE, exe, ("-O1", "-Wall", "-Wextra", "-Werror"))


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return built_fmus(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def peer() -> Iterator[int]:
    """Port of a peer answering LabviewLink's estimates with the on-off controller (at
    the link's rate: the peer refuses a link at another rate than its controller's)."""
    make = functools.partial(COMPONENTS["OnOffController"].make, rate_hz=LinkParams().rate_hz)
    server = PeerServer("127.0.0.1", 0, controller_handler(make))
    thread = threading.Thread(target=server.serve, daemon=True)
    thread.start()
    yield server.address[1]
    server.stop()
    thread.join(timeout=10)


def test_every_python_fmu_has_a_fixed_input() -> None:
    assert set(INPUTS) == set(SCRIPTS)


def test_libpython_to_preload_exists() -> None:
    assert LIBPYTHON.is_file(), f"{LIBPYTHON}: this Python has no shared libpython"


def assert_prints_fmpy_outputs(
    stdout: str, fmu: Path, folder: Path, name: str, params: dict[str, float]
) -> None:
    """The host printed (value reference, value) of every Real output, each equal to FMPy's
    after STOP s of driving ``fmu`` in this process with INPUTS[name] and ``params``."""
    run_here = FmuRun(fmu, params=params)
    try:
        for port, value in INPUTS[name].items():
            run_here.set(port, value)
        for k in range(round(STOP / H)):
            assert run_here.step(k * H, H) == 0
        reference = run_here.outputs()
    finally:
        run_here.close()
    printed = {vr: float(value) for vr, value in (line.split() for line in stdout.splitlines())}
    assert printed == {str(v.valueReference): reference[v.name] for v in real_outputs(folder)}


@needs_cc
@pytest.mark.slow
@pytest.mark.long
@pytest.mark.parametrize("name", sorted(INPUTS))
def test_c_host_runs_and_exits_cleanly(
    fmus: dict[str, Path], host: Path, peer: int, name: str, tmp_path: Path
) -> None:
    folder = Path(extract(str(fmus[name]), unzipdir=str(tmp_path / "fmu")))
    assert (folder / "binaries" / "linux64" / PYTHONFMU_LOADER).is_file()
    params: dict[str, float] = {"port": peer} if name == "LabviewLink" else {}
    args = c_host_args(host, folder, name, **params)
    env = host_env(SITE_PACKAGES)
    assert "LD_PRELOAD" not in env

    def run(_: int) -> subprocess.CompletedProcess[str]:
        return subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)

    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = list(pool.map(run, range(RUNS)))
    codes = [p.returncode for p in procs]
    failed = [p.stderr[-2000:] for p in procs if p.returncode != 0]
    assert codes == [0] * RUNS, f"{name}: exit codes {codes}\n{failed[:1]}"
    results = {p.stdout for p in procs}
    assert len(results) == 1

    # The numbers of fmpy driving the same FMU in this process, with the same input.
    assert_prints_fmpy_outputs(results.pop(), fmus[name], folder, name, params)


@needs_cc
@pytest.mark.slow
def test_a_preloaded_libpython_is_used_as_it_is(
    fmus: dict[str, Path], host: Path, tmp_path: Path
) -> None:
    # A host that loads libpython itself (preloaded or linked): the binary loads no other.
    folder = Path(extract(str(fmus["Imu"]), unzipdir=str(tmp_path / "fmu")))
    args = c_host_args(host, folder, "Imu")
    procs = [
        subprocess.run(
            args,
            env=host_env(SITE_PACKAGES, preload=pre),
            capture_output=True,
            text=True,
            timeout=120,
        )
        for pre in (True, False)
    ]
    assert [p.returncode for p in procs] == [0, 0], procs[0].stderr[-2000:]
    assert procs[0].stdout == procs[1].stdout != ""


def refused_instantiate(args: list[str], pythonpath: str, model: str) -> tuple[str, list[str]]:
    """Run the host, which must stop at fmi2Instantiate: (the one line naming the FMU, all
    of stderr's lines)."""
    proc = subprocess.run(
        args, env=host_env(pythonpath), capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 1, proc.stderr[-2000:]
    lines = proc.stderr.splitlines()
    assert lines[-1] == "host: fmi2Instantiate returned NULL"
    found = [ln for ln in lines if ln.startswith(f"FMU {model}:")]
    assert len(found) == 1, lines
    return found[0], lines


@needs_cc
def test_a_missing_libpython_fails_instantiate_with_one_line(
    fmus: dict[str, Path], host: Path, tmp_path: Path
) -> None:
    folder = Path(extract(str(fmus["Imu"]), unzipdir=str(tmp_path / "fmu")))
    missing = tmp_path / "nowhere" / "libpython3.99.so.1.0"
    compile_loader(missing, folder / "binaries" / "linux64" / "Imu.so")
    line, lines = refused_instantiate(c_host_args(host, folder, "Imu"), SITE_PACKAGES, "Imu")
    assert line.startswith(f"FMU Imu: cannot load {missing} (")
    assert "nor libpython3.99.so.1.0 from the loader's search path" in line
    # the host's logger receives the same message
    assert any("logStatusError" in ln and f"cannot load {missing}" in ln for ln in lines), lines


def moved_away(folder: Path, elsewhere: Path) -> None:
    """Make the extracted FMU ``folder`` look built on another machine: its recorded
    site-packages folder does not exist here."""
    record_file = folder / "resources" / BUILD_RECORD
    record = json.loads(record_file.read_text())
    record["python"]["site_packages"] = [str(elsewhere / "site-packages")]
    record_file.write_text(json.dumps(record))


@needs_cc
@pytest.mark.slow
@pytest.mark.parametrize("name", ["MpcController", "Ekf"])
def test_on_the_building_machine_a_c_host_needs_no_setting(
    fmus: dict[str, Path], host: Path, name: str, tmp_path: Path
) -> None:
    # no PYTHONPATH, no LD_PRELOAD: the binary loads the building Python's libpython,
    # the FMU adds that Python's site-packages after the interpreter's default path
    folder = Path(extract(str(fmus[name]), unzipdir=str(tmp_path / "fmu")))
    env = dict(native_host_env(), OPENBLAS_NUM_THREADS="1")
    assert not any(k.startswith(("PYTHON", "LD_")) for k in env)
    proc = subprocess.run(
        c_host_args(host, folder, name), env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert_prints_fmpy_outputs(proc.stdout, fmus[name], folder, name, {})


@needs_cc
@pytest.mark.slow
def test_another_python_first_on_path_does_not_replace_the_builders_stdlib(
    fmus: dict[str, Path], host: Path, tmp_path: Path
) -> None:
    # A host's PATH whose first python3 is another installation (a system Python before
    # pyenv's or conda's, say): the embedded interpreter must still be the building one.
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    other = tmp_path / "other"
    (other / "bin").mkdir(parents=True)
    (other / "lib" / version / "lib-dynload").mkdir(parents=True)
    (other / "lib" / version / "os.py").write_text("")  # the landmark of a stdlib
    python3 = other / "bin" / "python3"
    python3.write_text("#!/bin/sh\n")
    python3.chmod(0o755)
    folder = Path(extract(str(fmus["Imu"]), unzipdir=str(tmp_path / "fmu")))
    env = dict(native_host_env(), OPENBLAS_NUM_THREADS="1")
    env["PATH"] = os.pathsep.join([str(other / "bin"), env.get("PATH", "")])
    proc = subprocess.run(
        c_host_args(host, folder, "Imu"), env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert_prints_fmpy_outputs(proc.stdout, fmus["Imu"], folder, "Imu", {})


@needs_cc
def test_missing_dependency_fails_instantiate_with_one_line(
    fmus: dict[str, Path], host: Path, tmp_path: Path
) -> None:
    # An interpreter without third-party packages, whatever the machine's base Python
    # holds: a sitecustomize on PYTHONPATH drops every site-packages folder at start-up.
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "sitecustomize.py").write_text(
        "import sys\nsys.path[:] = [p for p in sys.path if 'site-packages' not in p]\n"
    )
    folder = Path(extract(str(fmus["MpcController"]), unzipdir=str(tmp_path / "fmu")))
    moved_away(folder, tmp_path / "elsewhere")
    md = read_model_description(str(folder))
    args = [str(host), str(folder), "MpcController", md.guid, "0.1", str(H)]
    line, _ = refused_instantiate(args, str(bare), "MpcController")
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    match = re.fullmatch(
        rf"FMU MpcController: cannot import (\w+) \(No module named '\1'\); set PYTHONPATH "
        rf"to a Python {re.escape(version)} site-packages holding "
        rf"{re.escape(', '.join(DEPENDENCIES))}",
        line,
    )
    assert match is not None, line
    # The module named is indeed missing from that interpreter.
    base = Path(sys.base_prefix) / "bin" / f"python{version}"
    check = subprocess.run(
        [str(base), "-c", f"import {match[1]}"], env=host_env(str(bare)), capture_output=True
    )
    assert match[1] in DEPENDENCIES and check.returncode != 0


def test_missing_dependency_names_a_users_module_first() -> None:
    exc = ModuleNotFoundError("No module named 'torch'", name="torch")
    text = missing_dependency("MyBlock", exc)
    assert text is not None
    assert "cannot import torch" in text
    assert text.endswith("holding torch, " + ", ".join(DEPENDENCIES))
    own = ModuleNotFoundError("No module named 'components.x'", name="components.x")
    assert missing_dependency("MyBlock", own) is None
    broken = ImportError("\nnumpy is built for another Python\n\nsee the docs", name="numpy.core")
    text = missing_dependency("Imu", broken)
    assert text is not None and "\n" not in text
    assert text.startswith("FMU Imu: cannot import numpy (numpy is built for another Python);")


ONCE_PER_LIBRARY = """
import ctypes
from capsule_cosim.fmus import capsule_fmu_host as host
state = host._shared_state()
harmless = ctypes.cast(ctypes.CDLL(None).getpid, ctypes.c_void_p).value
state.finalizers["a.so"] = harmless
counts = [host.guard_exit(), host.guard_exit(), host.guard_exit(force=True)]
state.finalizers["b.so"] = harmless
counts.append(host.guard_exit())
print(*counts)
"""


def test_exit_guard_registers_each_library_once_in_a_python_host() -> None:
    # A Python host needs the loader's teardown before its static destructor, once.
    run = subprocess.run(
        [sys.executable, "-c", ONCE_PER_LIBRARY], capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["1", "0", "0", "1"]


WITHOUT_PYTHONFMU = """
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
lib.fmi2Instantiate.restype = ctypes.c_void_p
lib.fmi2DoStep.argtypes = (ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
lib.fmi2FreeInstance.argtypes = (ctypes.c_void_p,)
lib.fmi2GetVersion.restype = ctypes.c_char_p
c = lib.fmi2Instantiate(b"x", 1, b"{guid}", b"file:///nowhere", None, 0, 0)
lib.fmi2FreeInstance(c)
print(c, lib.fmi2DoStep(c, 0.0, 0.001, 1), lib.fmi2GetVersion().decode())
"""


@needs_cc
def test_without_pythonfmus_loader_every_call_fails_cleanly(tmp_path: Path) -> None:
    # the FMU binary alone: fmi2Instantiate returns NULL naming what is missing, and a
    # host that goes on calling gets fmi2Error instead of a crash
    binary = tmp_path / "Lonely.so"
    compile_loader(LIBPYTHON, binary)
    run = subprocess.run(
        [sys.executable, "-c", WITHOUT_PYTHONFMU, str(binary)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["None", "3", "2.0"]
    assert run.stderr.splitlines() == [
        f"FMU Lonely: cannot load pythonfmu's loader ({tmp_path / PYTHONFMU_LOADER}: "
        "cannot open shared object file: No such file or directory)"
    ]


def _record(resources: Path, version: str, folders: list[Path]) -> None:
    resources.mkdir(parents=True, exist_ok=True)
    python = {"version": version, "site_packages": [str(f) for f in folders]}
    (resources / BUILD_RECORD).write_text(json.dumps({"python": python}))


def test_the_building_pythons_folders_come_after_the_hosts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(capsule_fmu_host, "EMBEDDED", True)
    monkeypatch.setattr(sys, "path", list(sys.path))
    here = tmp_path / "site"
    here.mkdir()
    (here / "extra.pth").write_text(str(tmp_path / "from_pth") + "\n")
    (tmp_path / "from_pth").mkdir()
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    _record(tmp_path / "res", version, [here, tmp_path / "gone", Path(sys.path[-1])])
    before = list(sys.path)
    assert capsule_fmu_host.add_builder_site_packages(str(tmp_path / "res")) == [str(here)]
    assert sys.path[: len(before)] == before  # the host's own path first, unchanged
    assert sys.path[len(before) :] == [str(here), str(tmp_path / "from_pth")]


def test_another_pythons_folders_or_a_python_host_add_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sys, "path", list(sys.path))
    here = tmp_path / "site"
    here.mkdir()
    _record(tmp_path / "other", "2.7", [here])
    _record(tmp_path / "same", f"{sys.version_info.major}.{sys.version_info.minor}", [here])
    before = list(sys.path)
    monkeypatch.setattr(capsule_fmu_host, "EMBEDDED", True)
    assert capsule_fmu_host.add_builder_site_packages(str(tmp_path / "other")) == []
    assert capsule_fmu_host.add_builder_site_packages(str(tmp_path / "none")) == []
    monkeypatch.setattr(capsule_fmu_host, "EMBEDDED", False)  # FMPy, this master
    assert capsule_fmu_host.add_builder_site_packages(str(tmp_path / "same")) == []
    assert sys.path == before
