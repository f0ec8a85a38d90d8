"""Native physics against Python: the cost of one FMU step and the co-simulation speed.

Two measurements, the ``native`` section of ``bench.json``:

* **Step cost** of each native FMU (its ``fmi2DoStep`` of 1 ms alone, and with the
  exchange calls around it) (plant, drivers, IMU, camera:
  :mod:`capsule_cosim.harness.fmu.native`) and of its Python twin, both driven by the
  raw FMI calls the master makes per component step, through fmpy's ctypes bindings
  with preallocated arrays: ``fmi2SetReal`` of the inputs, ``fmi2DoStep`` and
  ``fmi2GetReal`` (and ``fmi2GetInteger`` for a sample counter) of the outputs, at a
  :data:`STEP_S` step with the fixed open-loop input :data:`OPEN_LOOP_INPUTS`. A block
  of steps is timed; the figure is the median over the blocks (Python and native
  interleaved), and the ratio is Python / native. A native step at 1 ms is mostly
  the fixed cost of three calls from Python into C, so the plant's model cost alone
  is measured too: one ``fmi2DoStep`` of :data:`LONG_STEP_S` (the plant sub-steps
  inside it), per simulated millisecond.
* **Step cost in a C host**: the bare ``fmi2DoStep`` (1 ms) of each FMU timed by a C
  importer (``c/step_timer.c``, compiled here), with no Python between it and the FMU:
  the FMU's own cost, the Python FMU's interpreter included. The plant's ratio of
  these is the native plant step's saving (``plant_step_ratio``).
* **Co-simulation speed**: the FMU-backend real-time factor of a paper scenario with
  native physics (``<name>_native``, :mod:`capsule_cosim.harness.scenarios.native`)
  and of the same scenario with the Python FMUs, each run by the co-simulation
  benchmark's FMU-backend worker in a fresh interpreter
  (:func:`capsule_cosim.harness.bench.cosim.run_worker`), interleaved repetition by
  repetition, medians (:func:`capsule_cosim.harness.bench.cosim.summarize_engine`).

The step timings run in a fresh interpreter too (``python -m
capsule_cosim.harness.bench.native CONFIG.json OUT.json``), which ends with
``os._exit`` once its results are written (pythonfmu's runtime can abort a process at
exit after several FMUs were freed). The FMUs timed are those of the archives the
co-simulations run. Where no C compiler exists the section says why, in one line,
and holds no figures.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2Integer, fmi2Real, fmi2ValueReference

from capsule_cosim.harness.bench.cosim import (
    WORKER_TIMEOUT_S,
    median_of,
    ratio_of,
    resolve_archive,
    run_worker,
    sha256,
    summarize_engine,
)
from capsule_cosim.harness.fmu.hosts import compile_host, native_host_env, python_host_env
from capsule_cosim.harness.fmu.native import NATIVE_MODELS, skip_reason
from capsule_cosim.harness.scenarios.native import NATIVE_SLOTS, NATIVE_SUFFIX
from capsule_cosim.harness.workspace import SOURCE_ROOT

STEP_S = 1e-3
"""Communication step of the step-cost measurement, s (the plant's in the scenarios)."""
FULL_STEPS = 20000
"""Steps per timed block of a full run."""
QUICK_STEPS = 2000
"""Steps per timed block of a quick run."""
WARMUP_STEPS = 200
"""Untimed steps before the first block."""
LONG_STEP_S = 1.0
"""Communication step of the plant's model-cost measurement, s."""
LONG_STEPS = (20, 3)
"""Long steps per block, full and quick."""
OPEN_LOOP_INPUTS: dict[str, dict[str, float]] = {
    "plant": {"i1": 0.6, "i2": 0.0, "i3": 0.6, "i4": 0.0},
    "driver": {"u1": 0.5, "u2": -0.3, "u3": 0.5, "u4": -0.3},
    "imu": {"omega": 0.1, "f_x": 1.0, "f_z": 9.5},
    "camera": {"theta": 0.3},
}
"""Fixed input of each slot: coil currents i_k (A; the capsule swings about its
equilibrium), current commands u_k (A), the IMU's omega (rad/s) and specific forces
(m/s2), the camera's pitch theta (rad)."""
ENGINES = ("python_fmu", "native_fmu")
"""The two co-simulations: the paper scenario with the Python FMUs, with native physics."""
WORKER = "capsule_cosim.harness.bench.native"
METHOD = (
    "per step: fmi2SetReal of the inputs + fmi2DoStep + fmi2GetReal (and fmi2GetInteger "
    "of a sample counter) of the outputs, raw ctypes calls through fmpy's bindings with "
    "preallocated arrays, step 1 ms, fixed open-loop input; a block of steps timed with "
    "perf_counter_ns, median over the blocks, Python and native interleaved"
)


class RawStepper:
    """One FMU instance stepped by the raw FMI calls, for timing.

    Parameters
    ----------
    fmu : Path
        The ``.fmu`` file.
    unzip : Path
        Extraction folder.
    inputs : mapping
        Value of every input (Real), held for the whole measurement.
    """

    def __init__(self, fmu: Path, unzip: Path, inputs: Mapping[str, float]) -> None:
        md = read_model_description(str(fmu))
        self.model = str(md.coSimulation.modelIdentifier)
        folder = extract(str(fmu), unzipdir=str(unzip))
        self.fmu = FMU2Slave(
            guid=md.guid, unzipDirectory=folder, modelIdentifier=self.model, instanceName="bench"
        )
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        ins = [v for v in md.modelVariables if v.causality == "input"]
        missing = [v.name for v in ins if v.name not in inputs]
        if missing:
            raise ValueError(f"{self.model}: no open-loop value for input(s) {missing}")
        reals = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        ints = [v for v in md.modelVariables if v.causality == "output" and v.type == "Integer"]
        self._in = _arrays(fmi2Real, [v.valueReference for v in ins], [inputs[v.name] for v in ins])
        self._real = _arrays(fmi2Real, [v.valueReference for v in reals])
        self._int = _arrays(fmi2Integer, [v.valueReference for v in ints])
        self.k = 0

    def block(self, n: int, h: float = STEP_S) -> float:
        """Wall time of ``n`` steps of ``h`` (set inputs, step, get outputs), s."""
        lib, c = self.fmu.dll, self.fmu.component
        set_real, do_step, get_real, get_int = (
            lib.fmi2SetReal,
            lib.fmi2DoStep,
            lib.fmi2GetReal,
            lib.fmi2GetInteger,
        )
        in_vr, n_in, in_val = self._in
        re_vr, n_re, re_val = self._real
        int_vr, n_int, int_val = self._int
        start = self.k
        t0 = time.perf_counter_ns()
        if n_int:
            for k in range(start, start + n):
                set_real(c, in_vr, n_in, in_val)
                if do_step(c, k * h, h, 1):
                    raise RuntimeError(f"{self.model}: fmi2DoStep failed at t = {k * h} s")
                get_real(c, re_vr, n_re, re_val)
                get_int(c, int_vr, n_int, int_val)
        else:
            for k in range(start, start + n):
                set_real(c, in_vr, n_in, in_val)
                if do_step(c, k * h, h, 1):
                    raise RuntimeError(f"{self.model}: fmi2DoStep failed at t = {k * h} s")
                get_real(c, re_vr, n_re, re_val)
        elapsed = (time.perf_counter_ns() - t0) * 1e-9
        self.k = start + n
        return elapsed

    def step_block(self, n: int, h: float = STEP_S) -> float:
        """Wall time of ``n`` bare ``fmi2DoStep`` calls of ``h`` (inputs held), s."""
        lib, c = self.fmu.dll, self.fmu.component
        do_step = lib.fmi2DoStep
        start = self.k
        t0 = time.perf_counter_ns()
        for k in range(start, start + n):
            if do_step(c, k * h, h, 1):
                raise RuntimeError(f"{self.model}: fmi2DoStep failed at t = {k * h} s")
        elapsed = (time.perf_counter_ns() - t0) * 1e-9
        self.k = start + n
        return elapsed

    def long_block(self, n: int, h: float = LONG_STEP_S) -> float:
        """Wall time of ``n`` bare ``fmi2DoStep`` calls of ``h`` after the present time, s."""
        lib, c = self.fmu.dll, self.fmu.component
        t = self.k * STEP_S
        t0 = time.perf_counter_ns()
        for j in range(n):
            if lib.fmi2DoStep(c, t + j * h, h, 1):
                raise RuntimeError(f"{self.model}: fmi2DoStep of {h} s failed")
        elapsed = (time.perf_counter_ns() - t0) * 1e-9
        self.k += round(n * h / STEP_S)
        return elapsed

    def close(self) -> None:
        """Terminate and free the instance."""
        self.fmu.terminate()
        self.fmu.freeInstance()


def _arrays(ctype: Any, refs: list[int], values: list[float] | None = None) -> tuple[Any, int, Any]:
    """(value references, count, value buffer) as ctypes arrays."""
    n = len(refs)
    vals = (ctype * n)(*values) if values is not None else (ctype * n)()
    return (fmi2ValueReference * n)(*refs), n, vals


def measure_steps(config: Mapping[str, Any]) -> dict[str, Any]:
    """Time every FMU pair of ``config`` (what the worker process does).

    Parameters
    ----------
    config : mapping
        ``pairs``: slot -> {'python': fmu path, 'native': fmu path}; ``steps``, ``blocks``,
        ``long_steps``; ``work``: extraction folder.

    Returns
    -------
    dict
        Per slot: the two models, the per-step medians (us) and blocks, the ratio; and
        ``plant_long_step``: the plant's cost per simulated ms in one long step.
    """
    work = Path(config["work"])
    steps, blocks = int(config["steps"]), int(config["blocks"])
    steppers: dict[tuple[str, str], RawStepper] = {}
    try:
        for slot, pair in config["pairs"].items():
            for kind in ("python", "native"):
                unzip = work / f"{slot}_{kind}"
                steppers[(slot, kind)] = RawStepper(Path(pair[kind]), unzip, OPEN_LOOP_INPUTS[slot])
        for s in steppers.values():
            s.block(WARMUP_STEPS)
        us: dict[tuple[str, str], list[float]] = {key: [] for key in steppers}
        step_us: dict[tuple[str, str], list[float]] = {key: [] for key in steppers}
        for _ in range(blocks):
            for key, s in steppers.items():
                us[key].append(s.block(steps) / steps * 1e6)
                step_us[key].append(s.step_block(steps) / steps * 1e6)
        long_us: dict[str, list[float]] = {"python": [], "native": []}
        n_long = int(config["long_steps"])
        for _ in range(blocks):
            for kind in long_us:
                wall = steppers[("plant", kind)].long_block(n_long)
                long_us[kind].append(wall / (n_long * LONG_STEP_S / STEP_S) * 1e6)
    finally:
        for s in steppers.values():
            s.close()
    out: dict[str, Any] = {}
    for slot in config["pairs"]:
        py, nat = median_of(us[(slot, "python")]), median_of(us[(slot, "native")])
        out[slot] = {
            "python_model": steppers[(slot, "python")].model,
            "native_model": steppers[(slot, "native")].model,
            "python_us": py,
            "native_us": nat,
            "python_us_blocks": us[(slot, "python")],
            "native_us_blocks": us[(slot, "native")],
            "ratio": py / nat if py and nat else None,
            "python_do_step_us": (py_s := median_of(step_us[(slot, "python")])),
            "native_do_step_us": (nat_s := median_of(step_us[(slot, "native")])),
            "do_step_ratio": py_s / nat_s if py_s and nat_s else None,
        }
    py_l, nat_l = median_of(long_us["python"]), median_of(long_us["native"])
    out["plant_long_step"] = {
        "step_s": LONG_STEP_S,
        "python_us_per_ms": py_l,
        "native_us_per_ms": nat_l,
        "ratio": py_l / nat_l if py_l and nat_l else None,
    }
    return out


def _extract_member(archive: Path, model: str, dest: Path) -> Path:
    """Copy ``resources/<model>.fmu`` out of ``archive`` into ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / f"{model}.fmu"
    with zipfile.ZipFile(archive) as zf:
        target.write_bytes(zf.read(f"resources/{model}.fmu"))
    return target


def run_step_worker(config: dict[str, Any], prefix: Path) -> dict[str, Any]:
    """:func:`measure_steps` in a fresh interpreter; its result, or ``{'error': ...}``."""
    cfg_file, out_file = prefix.with_suffix(".config.json"), prefix.with_suffix(".json")
    cfg_file.write_text(json.dumps(config))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", WORKER, str(cfg_file), str(out_file)]
    try:
        proc = subprocess.run(
            cmd, cwd=SOURCE_ROOT, env=env, capture_output=True, text=True, timeout=WORKER_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {WORKER_TIMEOUT_S:g} s"}
    if not out_file.is_file():
        tail = (proc.stderr or "").strip().splitlines()[-3:]
        return {"error": f"exited with status {proc.returncode}: " + " | ".join(tail)}
    result: dict[str, Any] = json.loads(out_file.read_text())
    return result


STEP_TIMER_SOURCE = Path(__file__).with_name("c") / "step_timer.c"
"""A C importer that times bare fmi2DoStep calls (no Python between it and the FMU)."""
C_HOST_TIMEOUT_S = 300.0


def build_step_timer(dest: Path) -> Path:
    """Compile :data:`STEP_TIMER_SOURCE` into ``dest`` (RuntimeError without a compiler)."""
    return compile_host(STEP_TIMER_SOURCE, dest / "step_timer", ("-O2",))


def c_host_do_step_us(
    timer: Path, fmu: Path, unzip: Path, inputs: Mapping[str, float], steps: int, blocks: int
) -> float:
    """Median over ``blocks`` of the mean fmi2DoStep (1 ms) of ``fmu`` in the C host, us.

    A Python FMU gets the host environment of docs/interface.md (libpython preloaded,
    site-packages on PYTHONPATH); a native one runs with no Python setting.

    Raises
    ------
    RuntimeError
        The host failed (its last line of stderr).
    """
    md = read_model_description(str(fmu))
    model = str(md.coSimulation.modelIdentifier)
    folder = extract(str(fmu), unzipdir=str(unzip))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    native = model in NATIVE_MODELS
    env = native_host_env() if native else python_host_env()
    args = [str(timer), folder, model, md.guid, repr(STEP_S), str(steps), str(blocks)]
    args += [f"{vr[name]}={value!r}" for name, value in inputs.items()]
    proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=C_HOST_TIMEOUT_S)
    lines = proc.stdout.split()
    if proc.returncode != 0 or len(lines) != blocks:
        tail = (proc.stderr or "").strip().splitlines()[-1:]
        raise RuntimeError(f"{model} in the C host: status {proc.returncode} {' '.join(tail)}")
    return float(statistics.median(float(x) for x in lines)) * 1e-3


def measure_c_host(
    pairs: Mapping[str, Mapping[str, str]], steps: int, blocks: int, work: Path
) -> dict[str, dict[str, float | None]]:
    """fmi2DoStep of each Python FMU and its native twin in the C host, us, and the ratio."""
    timer = build_step_timer(work / "c_host")
    out: dict[str, dict[str, float | None]] = {}
    for slot, pair in pairs.items():
        py, nat = (
            c_host_do_step_us(
                timer,
                Path(pair[kind]),
                work / "c_host" / f"{slot}_{kind}",
                OPEN_LOOP_INPUTS[slot],
                steps,
                blocks,
            )
            for kind in ("python", "native")
        )
        out[slot] = {"python_us": py, "native_us": nat, "ratio": ratio_of(py, nat)}
    return out


def bench_native(base: str, stop: float, reps: int, quick: bool, work: Path) -> dict[str, Any]:
    """The ``native`` section of ``bench.json``.

    Parameters
    ----------
    base : str
        Paper scenario name; its native variant is ``base + '_native'``.
    stop : float
        Co-simulation stop time, s.
    reps : int
        Repetitions of each co-simulation, and timed blocks of the step cost.
    quick : bool
        :data:`QUICK_STEPS` per block instead of :data:`FULL_STEPS`.
    work : Path
        Folder for the frozen archives, the extracted FMUs and the workers' files.

    Returns
    -------
    dict
        ``step_us`` (per slot), ``plant_step_ratio``, ``plant_long_step``, ``engines``,
        ``rtf_python_fmu``, ``rtf_native_fmu``, ``rtf_ratio``; or ``skipped`` (one
        line) with the figures None when the native FMUs cannot be built here.
    """
    name = base + NATIVE_SUFFIX
    out: dict[str, Any] = {
        "scenario": name,
        "python_scenario": base,
        "stop_time_s": stop,
        "reps": reps,
        "skipped": skip_reason(),
        "plant_step_ratio": None,
        "rtf_python_fmu": None,
        "rtf_native_fmu": None,
        "rtf_ratio": None,
    }
    if out["skipped"] is not None:
        return out
    work.mkdir(parents=True, exist_ok=True)
    frozen: dict[str, Path] = {}
    for engine, scenario in zip(ENGINES, (base, name), strict=True):
        frozen[engine] = work / f"{scenario}.ssp"
        shutil.copyfile(resolve_archive(scenario), frozen[engine])
    out["archive_sha256"] = {e: sha256(p) for e, p in frozen.items()}
    pairs = {}
    for slot, model in NATIVE_SLOTS.items():
        twin = NATIVE_MODELS[model].component
        pairs[slot] = {
            "python": str(_extract_member(frozen["python_fmu"], twin, work / "python")),
            "native": str(_extract_member(frozen["native_fmu"], model, work / "native")),
        }
    steps = QUICK_STEPS if quick else FULL_STEPS
    config = {
        "pairs": pairs,
        "steps": steps,
        "blocks": reps,
        "long_steps": LONG_STEPS[1 if quick else 0],
        "work": str(work / "unzip"),
    }
    print(f"bench: native step cost, {reps} x {steps} steps", file=sys.stderr, flush=True)
    measured = run_step_worker(config, work / "steps")
    out["step_method"] = METHOD
    out["step_s"] = STEP_S
    out["steps_per_block"] = steps
    out["inputs"] = {slot: OPEN_LOOP_INPUTS[slot] for slot in NATIVE_SLOTS}
    if "error" in measured:
        out["step_error"] = measured["error"]
    else:
        out["plant_long_step"] = measured.pop("plant_long_step")
        out["step_us"] = measured
    print(f"bench: native step cost in a C host, {reps} x {steps} steps", file=sys.stderr)
    try:
        out["c_host_do_step_us"] = measure_c_host(pairs, steps, reps, work)
        # The plant step is its fmi2DoStep as a C importer sees it: the FMU's own cost.
        # From Python (step_us) each call also pays the same ctypes crossing for both.
        out["plant_step_ratio"] = out["c_host_do_step_us"]["plant"]["ratio"]
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        out["c_host_error"] = str(exc)
    print(f"bench: {base} with native physics, {reps} x {stop:g} s", file=sys.stderr, flush=True)
    runs: dict[str, list[dict[str, Any]]] = {e: [] for e in ENGINES}
    for rep in range(reps):
        for e in ENGINES:
            res = run_worker("master_fmu", frozen[e], stop, work / f"{e}_{rep}")
            runs[e].append(res)
            wall = res.get("wall_s")
            shown = f"{wall:.3f} s" if isinstance(wall, float) else res.get("error", "?")
            print(f"  rep {rep + 1}/{reps} {e:18s} {shown}", file=sys.stderr, flush=True)
    out["engines"] = {e: summarize_engine(runs[e], stop) for e in ENGINES}
    out["rtf_python_fmu"] = out["engines"]["python_fmu"].get("rtf")
    out["rtf_native_fmu"] = out["engines"]["native_fmu"].get("rtf")
    out["rtf_ratio"] = ratio_of(out["rtf_native_fmu"], out["rtf_python_fmu"])
    return out


def worker(argv: list[str]) -> int:
    """``CONFIG.json OUT.json``: run :func:`measure_steps`, write its result."""
    config = json.loads(Path(argv[0]).read_text())
    Path(argv[1]).write_text(json.dumps(measure_steps(config), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    code = worker(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    # The results are written: skip the interpreter teardown, where pythonfmu's runtime
    # can abort the process after several FMUs were freed.
    os._exit(code)
