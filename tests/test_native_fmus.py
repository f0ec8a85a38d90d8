"""Native (C) FMUs: validity, the Python twins' interface and behaviour, a C host, no Python."""

from __future__ import annotations

import itertools
import math
import os
import shutil
import statistics
import subprocess
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.validation import validate_fmu
from test_fmu_support import FmuRun

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.cli.main import main as cli_main
from capsule_cosim.harness.fmu.build import build_fmus, stored_hash
from capsule_cosim.harness.fmu.hosts import compile_host
from capsule_cosim.harness.fmu.native import (
    NATIVE_MODELS,
    build_native_fmus,
    compiler,
    skip_reason,
)

pytestmark = pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))

H = 1e-3
HOST_SOURCE = Path(__file__).with_name("c_host") / "host.c"


@pytest.fixture(scope="module")
def native(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_native_fmus(tmp_path_factory.mktemp("native")).fmus


@pytest.fixture(scope="module")
def python_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    names = [m.component for m in NATIVE_MODELS.values()]
    return build_fmus(tmp_path_factory.mktemp("python"), names)


def plant_input(t: float) -> dict[str, float]:
    """Open-loop coil currents (A): lift, upright against the stop, fall, oscillate."""
    if t < 2.0:
        cur = (0.8, 0.0, 0.8, 0.0)
    elif t < 4.0:
        cur = (1.0, 1.0, 1.0, 1.0)
    elif t < 6.0:
        cur = (0.0, 0.0, 0.0, 0.0)
    else:
        a = 0.5 + 0.4 * math.sin(2.0 * t)
        cur = (a, 0.0, a, 0.0)
    return {f"i{k + 1}": c for k, c in enumerate(cur)}


def driver_input(t: float) -> dict[str, float]:
    """Current commands (A), saturating beyond +-1 A part of the time."""
    scale = 1.0 if t < 5.0 else 0.4
    return {f"u{k + 1}": 1.3 * scale * math.sin(1.7 * t + k) for k in range(4)}


def lockstep(
    name: str,
    fmu: Path,
    params: dict[str, float],
    stop: float,
    h: float,
    signal: Callable[[float], dict[str, float]],
) -> list[tuple[dict[str, float], dict[str, float]]]:
    """Step the Python block and the native FMU side by side; (block, native) outputs per step."""
    block = COMPONENTS[name].make(**params)
    run = FmuRun(fmu, params=params)
    out = []
    try:
        for k in range(round(stop / h)):
            t = k * h
            for port, value in signal(t).items():
                block.u[port] = value
                run.set(port, value)
            block.do_step(t, h)
            assert run.step(t, h) == 0
            out.append((dict(block.y), run.outputs()))
    finally:
        run.close()
    return out


# --- validity and layout ----------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(NATIVE_MODELS))
def test_validates_and_simulates(native: dict[str, Path], name: str) -> None:
    assert validate_fmu(str(native[name])) == []
    md = read_model_description(str(native[name]))
    result = simulate_fmu(str(native[name]))
    assert result["time"][-1] == pytest.approx(float(md.defaultExperiment.stopTime))
    for out in (v.name for v in md.modelVariables if v.causality == "output"):
        assert all(math.isfinite(x) for x in result[out])


@pytest.mark.parametrize("name", sorted(NATIVE_MODELS))
def test_same_interface_as_python_twin(
    native: dict[str, Path], python_fmus: dict[str, Path], name: str
) -> None:
    nat = read_model_description(str(native[name]))
    py = read_model_description(str(python_fmus[NATIVE_MODELS[name].component]))
    assert nat.coSimulation.modelIdentifier == name
    assert nat.coSimulation.needsExecutionTool is False
    assert len(nat.modelVariables) == len(py.modelVariables)
    for a, b in zip(nat.modelVariables, py.modelVariables, strict=True):
        for attr in ("name", "valueReference", "causality", "variability", "initial", "type"):
            assert getattr(a, attr) == getattr(b, attr), (a.name, attr)
        assert (a.unit, a.displayUnit, a.description) == (b.unit, b.displayUnit, b.description)
        # the accepted range the binary enforces is declared as the Python twin declares it
        assert (a.min, a.max) == (b.min, b.max), a.name
        if b.start is None:
            assert a.start is None, a.name
        else:
            assert float(a.start) == pytest.approx(float(b.start), rel=1e-15), a.name
    for attr in ("startTime", "stopTime", "stepSize", "tolerance"):
        assert getattr(nat.defaultExperiment, attr) == getattr(py.defaultExperiment, attr)

    def structure(md: object) -> list[tuple[str, list[str]]]:
        return [(u.variable.name, [d.name for d in u.dependencies]) for u in md.outputs]  # type: ignore[attr-defined]

    assert structure(nat) == structure(py)


@pytest.mark.parametrize("name", sorted(NATIVE_MODELS))
def test_archive_carries_binary_sources_and_header_license(
    native: dict[str, Path], name: str, tmp_path: Path
) -> None:
    with zipfile.ZipFile(native[name]) as zf:
        entries = set(zf.namelist())
        zf.extractall(tmp_path)
    assert f"binaries/linux64/{name}.so" in entries
    assert "documentation/licenses/fmi2-headers-BSD-2-Clause.txt" in entries
    md = read_model_description(str(native[name]))
    listed = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert listed and all(f"sources/{f}" in entries for f in listed)
    # The sources alone rebuild a working binary (what another platform would do).
    cc = compiler()
    assert cc is not None
    src = tmp_path / "sources"
    rebuilt = tmp_path / "rebuilt.so"
    cmd = [*cc, "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared"]
    subprocess.run([*cmd, "-o", str(rebuilt), *listed, "-lm"], cwd=src, check=True)
    shutil.copy(rebuilt, tmp_path / "binaries" / "linux64" / f"{name}.so")
    md_path = tmp_path / "modelDescription.xml"
    assert md_path.is_file()
    reference = simulate_fmu(str(native[name]), stop_time=0.5)
    again = simulate_fmu(str(tmp_path), stop_time=0.5)
    for field in reference.dtype.names:
        assert list(again[field]) == list(reference[field]), field


def test_build_is_deterministic_and_incremental(tmp_path: Path) -> None:
    first = build_native_fmus(tmp_path / "a").fmus
    second = build_native_fmus(tmp_path / "b", force=True).fmus
    for name in first:
        assert first[name].read_bytes() == second[name].read_bytes(), name
        assert stored_hash(first[name]) == stored_hash(second[name])
    stamps = {n: p.stat().st_mtime_ns for n, p in first.items()}
    time.sleep(0.01)
    build_native_fmus(tmp_path / "a")
    assert {n: p.stat().st_mtime_ns for n, p in first.items()} == stamps


def test_no_compiler_is_one_line_and_skips(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    result = build_native_fmus(tmp_path / "out")
    assert result.fmus == {}
    assert result.skipped is not None and "no C compiler" in result.skipped
    assert "\n" not in result.skipped
    rc = cli_main(["build", "CapsulePlantNative", "--no-ssp", "--dest", str(tmp_path / "cli")])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out == [result.skipped]
    assert not (tmp_path / "cli" / "CapsulePlantNative.fmu").exists()


# --- behaviour against the Python twins ---------------------------------------------------


@pytest.mark.parametrize(
    "params",
    [{}, {"theta0": math.pi / 2, "restitution": 0.6}, {"substep_s": 1.3e-4, "c_theta": 1e-6}],
    ids=["default", "upright-bouncy", "fine-damped"],
)
def test_plant_matches_python_plant_over_10_s(native: dict[str, Path], params: dict) -> None:
    rows = lockstep("CapsulePlant", native["CapsulePlantNative"], params, 10.0, H, plant_input)
    theta = [(b["theta"], n["theta"]) for b, n in rows]
    assert max(math.degrees(abs(a - b)) for a, b in theta) <= 1e-9
    assert max(abs(b["omega"] - n["omega"]) for b, n in rows) <= 1e-9
    for out in ("f_x", "f_z"):
        assert max(abs(b[out] - n[out]) for b, n in rows) <= 1e-9
    # The input reaches both stops, so the contact law is exercised.
    assert min(a for a, _ in theta) == 0.0
    assert max(a for a, _ in theta) == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("model", [0, 1])
def test_driver_matches_python_driver_over_10_s(native: dict[str, Path], model: int) -> None:
    params = {"model": model}
    rows = lockstep("CurrentDriver", native["CurrentDriverNative"], params, 10.0, H, driver_input)
    worst = max(abs(b[k] - n[k]) for b, n in rows for k in b)
    assert worst <= 1e-12
    assert max(abs(b["i1"]) for b, _ in rows) > 0.9


NOISE_FREE = {
    "Imu": {"gyro_noise": 0.0, "acc_noise": 0.0, "gyro_bias_walk": 0.0},
    "Camera": {"noise": 0.0},
}


@pytest.mark.parametrize("h", [1e-3, 7e-3, 0.05])
@pytest.mark.parametrize(
    "params", [{}, {"latency_s": 0.0}, {"latency_s": 0.035, "rate_hz": 40.0}], ids=str
)
def test_imu_samples_counters_latency_as_python(
    native: dict[str, Path], params: dict, h: float
) -> None:
    def signal(t: float) -> dict[str, float]:
        return {"omega": math.sin(3 * t), "f_x": math.cos(2 * t), "f_z": 9.81 - 0.1 * t}

    p = {**NOISE_FREE["Imu"], **params}
    rows = lockstep("Imu", native["ImuNative"], p, 2.0, h, signal)
    assert [n for _, n in rows] == [b for b, _ in rows]
    assert rows[-1][1]["sample"] > 10


@pytest.mark.parametrize("h", [1e-3, 0.02])
@pytest.mark.parametrize(
    "params",
    [{}, {"hold_rate_hz": 5.0, "latency_s": 0.05}, {"hold_rate_hz": 1.0, "frame_rate_hz": 24.0}],
    ids=str,
)
def test_camera_holds_counters_latency_as_python(
    native: dict[str, Path], params: dict, h: float
) -> None:
    def signal(t: float) -> dict[str, float]:
        return {"theta": 0.5 + 0.3 * math.sin(2 * t)}

    p = {**NOISE_FREE["Camera"], **params}
    rows = lockstep("Camera", native["CameraNative"], p, 3.0, h, signal)
    assert [n for _, n in rows] == [b for b, _ in rows]
    assert rows[-1][1]["frame"] >= 3


def sampled_values(
    name: str, fmu: Path, params: dict, inputs: dict[str, float], period: float, n: int
) -> tuple[list[dict[str, float]], list[dict[str, float]]]:
    """Per-sample outputs of the Python block and the native FMU, stepped once per sample."""
    rows = lockstep(name, fmu, params, n * period, period, lambda t: inputs)
    return [b for b, _ in rows], [x for _, x in rows]


def test_imu_noise_statistics_as_python(native: dict[str, Path]) -> None:
    inputs = {"omega": 0.2, "f_x": 1.0, "f_z": 9.0}
    n = 20000
    params = {"gyro_bias_walk": 0.0, "latency_s": 0.0}
    py, nat = sampled_values("Imu", native["ImuNative"], params, inputs, 0.02, n)
    for out, sigma in (("gyro", 1.3e-3), ("acc_x", 0.011), ("acc_z", 0.011)):
        s_py = statistics.stdev(r[out] for r in py)
        s_nat = statistics.stdev(r[out] for r in nat)
        assert s_nat / s_py == pytest.approx(1.0, abs=0.05), out
        assert s_nat / sigma == pytest.approx(1.0, abs=0.05), out
    # Bias random walk: increments of sigma_w sqrt(dt) per sample.
    walk = {"gyro_noise": 0.0, "latency_s": 0.0}
    py, nat = sampled_values("Imu", native["ImuNative"], walk, inputs, 0.02, n)
    steps = [
        statistics.stdev(b["gyro"] - a["gyro"] for a, b in itertools.pairwise(r[1:]))
        for r in (py, nat)
    ]
    assert steps[1] / steps[0] == pytest.approx(1.0, abs=0.05)
    assert steps[1] / (2e-4 * math.sqrt(0.02)) == pytest.approx(1.0, abs=0.05)


def test_camera_noise_statistics_as_python(native: dict[str, Path]) -> None:
    py, nat = sampled_values("Camera", native["CameraNative"], {}, {"theta": 0.4}, 1 / 30, 20000)
    s_py = statistics.stdev(r["theta_cam"] for r in py)
    s_nat = statistics.stdev(r["theta_cam"] for r in nat)
    assert s_nat / s_py == pytest.approx(1.0, abs=0.05)
    assert s_nat / math.radians(0.3) == pytest.approx(1.0, abs=0.05)
    assert statistics.fmean(r["theta_cam"] for r in nat) == pytest.approx(0.4, abs=1e-4)


@pytest.mark.parametrize("name", ["ImuNative", "CameraNative"])
def test_noise_is_seeded(native: dict[str, Path], name: str) -> None:
    def run(seed: int) -> list[dict[str, float]]:
        fmu = FmuRun(native[name], params={"seed": seed})
        rows = []
        for k in range(100):
            assert fmu.step(k * 0.02, 0.02) == 0
            rows.append(fmu.outputs())
        fmu.close()
        return rows

    assert run(7) == run(7)
    assert run(7) != run(8)


# --- FMI behaviour ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (
            {"substep_s": 0.02},
            "CapsulePlantNative: parameter substep_s = 0.02 s is out of range: "
            "accepted >= 1e-06 and <= 0.01",
        ),
        (  # in range, but the centripetal term of the outputs overflows
            {"omega0": 1e300},
            "CapsulePlantNative: outputs not finite at the initial state (theta0, omega0): "
            "omega = 1e+300 rad/s",
        ),
        (  # each in range, but the start is beyond the upper stop
            {"theta_max": 1.0, "theta0": 1.25},
            "CapsulePlantNative: parameter theta0 = 1.25 rad is outside the stops "
            "[theta_min, theta_max] = [0, 1] rad",
        ),
    ],
)
def test_bad_parameter_names_parameter_value_and_range(
    native: dict[str, Path], tmp_path: Path, params: dict[str, float], message: str
) -> None:
    messages: list[str] = []

    def logger(env: object, name: bytes, status: int, category: bytes, msg: bytes) -> None:
        messages.append(msg.decode())

    md = read_model_description(str(native["CapsulePlantNative"]))
    folder = extract(str(native["CapsulePlantNative"]), unzipdir=str(tmp_path / "fmu"))
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=folder,
        modelIdentifier="CapsulePlantNative",
        instanceName="bad",
    )
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    fmu.instantiate(callbacks=callbacks)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu.setReal([vr[name] for name in params], list(params.values()))
    status = fmu.dll.fmi2ExitInitializationMode(fmu.component)
    fmu.freeInstance()
    assert status == 3  # fmi2Error
    assert messages == [message]


def test_non_finite_input_discards_step_with_reason(native: dict[str, Path]) -> None:
    log: list[tuple[int, str]] = []
    run = FmuRun(native["CurrentDriverNative"], log=log)
    try:
        run.set("u2", math.nan)
        assert run.step(0.0, H) == 2  # fmi2Discard
        assert any("input u2 = nan at t = 0.000000 s is not finite" in m for _, m in log)
        run.set("u2", 0.0)
        assert run.step(H, H) == 2  # a failed instance refuses further steps
    finally:
        run.close()


def test_failed_step_ends_fmpy_run_where_python_twin_ends(
    native: dict[str, Path], python_fmus: dict[str, Path]
) -> None:
    # after a discarded step FMPy asks fmi2GetBooleanStatus(fmi2Terminated) and
    # fmi2GetRealStatus(fmi2LastSuccessfulTime): both twins must answer them alike
    signal = np.array(
        [(0.0, 0.2), (0.0095, 0.2), (0.0105, math.nan), (1.0, math.nan)],
        dtype=[("time", float), ("u1", float)],
    )
    ends, reasons = {}, {}
    for name in ("CurrentDriverNative", "CurrentDriver"):
        log: list[str] = []
        fmu = native.get(name) or python_fmus[name]
        result = simulate_fmu(
            fmu,
            stop_time=0.1,
            step_size=H,
            input=signal,
            logger=lambda _c, _n, status, _cat, msg, log=log: log.append(msg.decode()),
            debug_logging=True,
        )
        ends[name] = float(result["time"][-1])
        reasons[name] = [m for m in log if "not finite" in m]
    assert ends["CurrentDriverNative"] == ends["CurrentDriver"]
    assert 0.009 < ends["CurrentDriver"] < 0.012, ends
    for name, found in reasons.items():
        assert len(found) == 1 and "input u1 = nan" in found[0], (name, found)


@pytest.mark.parametrize("name", sorted(NATIVE_MODELS))
def test_fmu_state_restores_everything(native: dict[str, Path], name: str) -> None:
    run = FmuRun(native[name])
    try:
        for k in range(137):
            for port in run.names("input"):
                run.set(port, 0.3 + 0.2 * math.sin(0.05 * k))
            assert run.step(k * H, H) == 0
        state = run.fmu.getFMUstate()
        after = []
        for _ in range(2):
            run.fmu.setFMUstate(state)
            rows = []
            for k in range(137, 400):
                assert run.step(k * H, H) == 0
                rows.append(run.outputs())
            after.append(rows)
        run.fmu.freeFMUstate(state)
        assert after[0] == after[1]
    finally:
        run.close()


# --- a C host, no Python in the process ---------------------------------------------------


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("host") / "host"
    return compile_host(HOST_SOURCE, exe, ("-O1", "-Wall", "-Wextra", "-Werror"))


HOST_INPUTS = {
    "CapsulePlantNative": {"i1": 0.6, "i3": 0.6},
    "CurrentDriverNative": {"u1": 0.5, "u2": -2.0},
    "ImuNative": {"omega": 0.1, "f_x": 1.0, "f_z": 9.5},
    "CameraNative": {"theta": 0.3},
}


@pytest.mark.parametrize("name", sorted(NATIVE_MODELS))
def test_c_host_runs_each_native_fmu_without_python(
    native: dict[str, Path], host: Path, name: str, tmp_path: Path
) -> None:
    folder = Path(extract(str(native[name]), unzipdir=str(tmp_path / "fmu")))
    so = folder / "binaries" / "linux64" / f"{name}.so"
    needed = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True)
    libs = [ln for ln in needed.stdout.splitlines() if "(NEEDED)" in ln]
    assert libs and not any("python" in ln.lower() for ln in libs), libs

    md = read_model_description(str(folder))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    args = [str(host), str(folder), name, md.guid, "2", str(H)]
    for v in outs:
        args += ["-o", str(v.valueReference)]
    args += [f"{vr[k]}={v!r}" for k, v in HOST_INPUTS[name].items()]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "LD_"))}
    assert not any(k.startswith("PYTHON") for k in env)

    results = set()
    for _ in range(10):  # fresh processes: each must exit cleanly
        proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        results.add(proc.stdout)
    assert len(results) == 1

    # The same numbers as fmpy driving the same binary with the same fixed input.
    printed = dict(line.split() for line in results.pop().splitlines())
    run = FmuRun(native[name])
    try:
        for port, value in HOST_INPUTS[name].items():
            run.set(port, value)
        for k in range(round(2.0 / H)):
            assert run.step(k * H, H) == 0
        reference = run.outputs()
    finally:
        run.close()
    for v in outs:
        assert float(printed[str(v.valueReference)]) == reference[v.name], v.name
