"""One timed co-simulation run per engine, for ``capsule-cosim bench``.

Each run happens in a fresh interpreter (``python -m capsule_cosim.harness.bench.engines
ENGINE ARCHIVE STOP PREFIX``), so every engine starts from the same state, a crash at
teardown (pythonfmu's runtime, after several FMUs were freed) cannot take the
benchmark down, and the runs of different engines can be interleaved. A run writes
``PREFIX.json`` (timings, counts) and ``PREFIX.npz`` (``time`` s, ``theta`` rad: the
plant pitch) before it tears down.

Engines
-------
``master_fmu``
    This master, FMU backend (FMPy ``FMU2Slave``, raw ctypes calls).
``master_fmu_timed``
    The same, with every raw FMU call of each
    :class:`~capsule_cosim.harness.master.FmuSlave` (its bound ``fmi2Set*`` and
    ``fmi2Get*`` calls and ``fmi2DoStep``) wrapped in ``perf_counter_ns``
    accumulation: the time spent inside FMU calls.
``master_inprocess``
    This master, in-process backend (the registry's plain-Python blocks).
``master_noop``
    This master with no-op slaves of the same shape (inputs, outputs, steps): the
    master loop alone (cross-check of the overhead).
``profile_fmu``
    ``master_fmu`` under :mod:`cProfile`; also writes ``PREFIX.prof.txt``.
``fmpy_ssp``
    ``fmpy.ssp.simulate_ssp`` on the archive (1 ms global step, its own loop).
``libcosim``
    libcosim through libcosimpy on the archive (:mod:`capsule_cosim.harness.bench.libcosim`).

Wall times are of the simulation loop: set-up (extraction, instantiation,
initialisation) is reported separately as ``setup_s``.
"""

from __future__ import annotations

import cProfile
import ctypes
import dataclasses
import io
import json
import math
import os
import pstats
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from capsule_cosim.harness.bench.fmpy_ssp import simulate_with_fmpy
from capsule_cosim.harness.bench.libcosim import run_libcosim
from capsule_cosim.harness.master import FmuSlave, ParamValue, Slave, Variable, to_fraction
from capsule_cosim.harness.run.assemble import build_execution
from capsule_cosim.harness.ssp import load_scenario

ENGINES = (
    "master_fmu",
    "master_fmu_timed",
    "master_inprocess",
    "master_noop",
    "profile_fmu",
    "fmpy_ssp",
    "libcosim",
)
PITCH = "plant.theta"
"""The compared trajectory."""


class NoopSlave(Slave):
    """A slave of the same shape as another that does nothing (master overhead alone).

    Parameters
    ----------
    like : Slave
        Set-up and bound slave whose name, bound inputs and outputs, and present
        outputs are copied.
    """

    def __init__(self, like: Slave) -> None:
        super().__init__(like.name)
        self._variables = dict(like.variables)
        self.bind(like.inputs, like.outputs)
        self._out = like.get_outputs()

    @property
    def variables(self) -> Mapping[str, Variable]:
        return self._variables

    def setup(self, start_values: Mapping[str, ParamValue], start_time: float) -> None:
        """Nothing to set up."""

    def set_inputs(self, values: Sequence[float]) -> None:
        """Ignore the inputs."""

    def do_step(self, t: float, h: float) -> None:
        """Do nothing."""

    def get_outputs(self) -> list[float]:
        return list(self._out)

    def set_value(self, name: str, value: float) -> None:
        """Ignore timed events."""

    def get_value(self, name: str) -> float:
        return 0.0


class CallTimer:
    """Accumulates the time spent inside wrapped callables (``perf_counter_ns``).

    Attributes
    ----------
    timer_ns : float
        Median length of an empty timed interval, ns.
    """

    def __init__(self) -> None:
        self.by_key: dict[str, list[int]] = {}
        """``'slave call'`` -> [ns inside, calls]."""
        self.raw_call_ns = 0.0
        """One raw ctypes call of a trivial C function (libc ``labs``), ns: the floor of
        any FMU call made through ctypes."""
        self.timer_ns = self.calibrate()
        self.outside_ns = self.calibrate_wrapper()

    def calibrate_wrapper(self, n: int = 50001) -> float:
        """Cost of the wrapper outside its timed interval, ns per call.

        Times ``n`` calls of a trivial ctypes function raw and wrapped: the difference
        per call is the wrapper's cost, of which one timer read (:attr:`timer_ns`)
        falls inside the interval. The function takes four arguments, as every FMU
        call the master makes does (the wrapper passes its arguments on as a tuple,
        whose cost grows with their number): libc ``memccpy`` of no bytes. The raw
        call floor (:attr:`raw_call_ns`) is that of libc ``labs``, one argument.
        """
        try:
            libc = ctypes.CDLL(None)
            labs, memccpy = libc.labs, libc.memccpy
        except (OSError, AttributeError):
            return 0.0
        labs.argtypes, labs.restype = [ctypes.c_long], ctypes.c_long
        memccpy.restype = ctypes.c_void_p
        buf = ctypes.create_string_buffer(8)
        a, b, c, d = buf, buf, ctypes.c_int(0), ctypes.c_size_t(0)
        probe = CallTimer.__new__(CallTimer)
        probe.by_key = {}
        wrapped = probe.wrap(memccpy)
        best_labs = best_raw = best_wrapped = math.inf
        for _ in range(5):
            t0 = time.perf_counter_ns()
            for _ in range(n):
                labs(-3)
            best_labs = min(best_labs, time.perf_counter_ns() - t0)
            t0 = time.perf_counter_ns()
            for _ in range(n):
                memccpy(a, b, c, d)
            best_raw = min(best_raw, time.perf_counter_ns() - t0)
            t0 = time.perf_counter_ns()
            for _ in range(n):
                wrapped(a, b, c, d)
            best_wrapped = min(best_wrapped, time.perf_counter_ns() - t0)
        self.raw_call_ns = best_labs / n
        return max(0.0, (best_wrapped - best_raw) / n - self.timer_ns)

    @staticmethod
    def calibrate(n: int = 20001) -> float:
        """Median length of an empty ``perf_counter_ns`` interval, ns."""
        pc = time.perf_counter_ns
        d = np.empty(n)
        for k in range(n):
            t0 = pc()
            d[k] = pc() - t0
        return float(np.median(d))

    @property
    def ns(self) -> int:
        """Total time inside the wrapped calls, ns (each interval includes one timer
        read; :attr:`timer_ns` estimates that cost)."""
        return sum(ns for ns, _ in self.by_key.values())

    @property
    def calls(self) -> int:
        """Number of wrapped calls made."""
        return sum(n for _, n in self.by_key.values())

    def wrap(self, f: Callable[..., Any], key: str = "") -> Callable[..., Any]:
        """``f``, a function of four arguments (every FMU call the master makes), with
        its call time added to ``by_key[key]``. The wrapper takes its four arguments by
        name and updates one list, so that its own cost, which the master overhead must
        not include, stays small and close to what :meth:`calibrate_wrapper` measures.
        """
        pc = time.perf_counter_ns
        acc = self.by_key.setdefault(key, [0, 0])

        def timed(a: Any, b: Any, c: Any, d: Any) -> Any:
            t0 = pc()
            r = f(a, b, c, d)
            acc[0] += pc() - t0
            acc[1] += 1
            return r

        return timed

    def per_key_us(self) -> dict[str, dict[str, float]]:
        """``{key: {us_per_call, calls, total_s}}``, the timer's own share removed."""
        return {
            k: {
                "us_per_call": max(0.0, ns / n - self.timer_ns) * 1e-3 if n else 0.0,
                "calls": n,
                "total_s": max(0.0, ns - n * self.timer_ns) * 1e-9,
            }
            for k, (ns, n) in self.by_key.items()
        }

    def inside_s(self) -> float:
        """Time inside the wrapped calls, s, less the timer's own share."""
        return max(0.0, (self.ns - self.calls * self.timer_ns) * 1e-9)

    def wrapper_s(self) -> float:
        """Estimated cost of the wrappers outside the timed intervals, s."""
        return self.calls * self.outside_ns * 1e-9


def time_fmu_calls(slave: FmuSlave, timer: CallTimer) -> None:
    """Wrap the raw ctypes calls of a bound FMU slave with ``timer``.

    The calls are those a step makes: each bound group's ``fmi2Set*``/``fmi2Get*``
    (``_in_groups``, ``_out_groups``) and ``fmi2DoStep`` (``_fDoStep``).
    """
    name = slave.name
    slave._in_groups = [
        dataclasses.replace(g, call=timer.wrap(g.call, f"{name} {g.name}"))
        for g in slave._in_groups
    ]
    slave._out_groups = [
        dataclasses.replace(g, call=timer.wrap(g.call, f"{name} {g.name}"))
        for g in slave._out_groups
    ]
    slave._fDoStep = timer.wrap(slave._fDoStep, f"{name} fmi2DoStep")
    slave.compile_calls()


def empty_call_us(slave: FmuSlave, n: int = 20000) -> float:
    """One ``fmi2GetReal`` of no variables on ``slave``, us (best of 3 runs of ``n``): the
    floor of a call into that FMU (for a Python FMU, the crossing into its interpreter)."""
    from fmpy.fmi2 import fmi2Real, fmi2ValueReference

    get = slave.exchange_library.fmi2GetReal  # as the master calls it
    c, refs, values = slave._c, (fmi2ValueReference * 1)(), (fmi2Real * 1)()
    none = ctypes.c_size_t(0)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter_ns()
        for _ in range(n):
            get(c, refs, none, values)
        best = min(best, time.perf_counter_ns() - t0)
    return best / n * 1e-3


def run_master(archive: Path, stop: float, engine: str) -> tuple[dict[str, Any], np.ndarray]:
    """Run this master (``master_*`` and ``profile_fmu``); returns (results, [time, theta])."""
    backend = "inprocess" if engine in ("master_inprocess", "master_noop") else "fmu"
    t0 = time.perf_counter()
    loaded = load_scenario(archive, backend=backend)
    try:
        ex, obs = build_execution(loaded, backend, record=(PITCH,))
        alg = ex.algorithm
        setup = time.perf_counter() - t0
        timer: CallTimer | None = None
        if engine == "master_noop":
            noop = [NoopSlave(s) for s in alg.slaves]
            alg.slaves[:] = noop
        if engine == "master_fmu_timed":
            timer = CallTimer()
            for s in alg.slaves:
                if isinstance(s, FmuSlave):
                    time_fmu_calls(s, timer)
        stop_f: Fraction = to_fraction(repr(stop))
        profile_text = None
        c1 = time.process_time()
        t1 = time.perf_counter()
        if engine == "profile_fmu":
            prof = cProfile.Profile()
            prof.enable()
            ex.run(stop_f)
            prof.disable()
            wall = time.perf_counter() - t1
            buf = io.StringIO()
            st = pstats.Stats(prof, stream=buf)
            st.sort_stats("tottime").print_stats(35)
            st.sort_stats("cumulative").print_stats(45)
            profile_text = buf.getvalue()
        else:
            ex.run(stop_f)
            wall = time.perf_counter() - t1
        cpu = time.process_time() - c1
        empty = (
            {s.name: empty_call_us(s) for s in alg.slaves if isinstance(s, FmuSlave)}
            if timer is not None
            else {}
        )
        t2 = time.perf_counter()
        ex.terminate()
        teardown = time.perf_counter() - t2
        steps = {s.name: n for s, n in zip(alg.slaves, alg.steps_taken, strict=True)}
        periods = {s.name: float(h) for s, h in zip(alg.slaves, alg.steps, strict=True)}
    finally:
        loaded.cleanup()
    data = obs.arrays()
    res: dict[str, Any] = {
        "engine": engine,
        "backend": backend,
        "wall_s": wall,
        "cpu_s": cpu,
        "setup_s": setup,
        "teardown_s": teardown,
        "sim_s": stop,
        "component_steps": steps,
        "component_step_s": periods,
        "total_component_steps": int(sum(steps.values())),
    }
    if timer is not None:
        res["fmu_calls_by_slave"] = timer.per_key_us()
        res["raw_ctypes_call_ns"] = timer.raw_call_ns
        res["empty_fmu_call_us"] = empty
        res["fmu_call_s"] = timer.inside_s()
        res["fmu_calls"] = timer.calls
        res["timer_ns"] = timer.timer_ns
        res["wrapper_outside_ns"] = timer.outside_ns
        res["wrapper_s"] = timer.wrapper_s()
    if profile_text is not None:
        res["profile_text"] = profile_text
    return res, np.vstack([data["time"], data[PITCH]])


def run_fmpy(archive: Path, stop: float) -> tuple[dict[str, Any], np.ndarray]:
    """``fmpy.ssp.simulate_ssp``: total call time, and the loop time estimated as the total
    minus the time of a one-step call (read_ssd, extraction, instantiation, teardown)."""
    step = 1e-3
    t0 = time.perf_counter()
    simulate_with_fmpy(archive, step, step)
    one_step = time.perf_counter() - t0
    t1 = time.perf_counter()
    r = simulate_with_fmpy(archive, stop, step)
    total = time.perf_counter() - t1
    # Row t holds the outputs of t + h: restamp to the time they describe.
    traj = np.vstack([np.asarray(r["time"], dtype=float) + step, np.asarray(r[PITCH], float)])
    components = sorted({n.partition(".")[0] for n in (r.dtype.names or ()) if "." in n})
    steps = len(r)  # one row per global step
    res = {
        "engine": "fmpy_ssp",
        "wall_s": max(total - one_step, 1e-9),
        "total_s": total,
        "setup_s": one_step,
        "sim_s": stop,
        "step_s": step,
        "rows": len(r),
        "total_component_steps": steps * len(components),
        "note": "every component at one global 1 ms step, Jacobi exchange; rows restamped t + h",
    }
    return res, traj


def run_engine(engine: str, archive: Path, stop: float) -> tuple[dict[str, Any], np.ndarray]:
    """Dispatch one engine run."""
    if engine.startswith("master_") or engine == "profile_fmu":
        return run_master(archive, stop, engine)
    if engine == "fmpy_ssp":
        return run_fmpy(archive, stop)
    if engine == "libcosim":
        return run_libcosim(archive, stop)
    raise ValueError(f"unknown engine {engine!r}; expected one of {ENGINES}")


def worker(argv: Sequence[str]) -> int:
    """``python -m capsule_cosim.harness.bench.engines ENGINE ARCHIVE STOP PREFIX``."""
    engine, archive, stop, prefix = argv[0], Path(argv[1]), float(argv[2]), Path(argv[3])
    try:
        res, traj = run_engine(engine, archive, stop)
    except Exception as exc:  # recorded, not raised: the bench records null with the reason
        res, traj = {"engine": engine, "error": f"{type(exc).__name__}: {exc}"}, np.zeros((2, 0))
    prof = res.pop("profile_text", None)
    if prof is not None:
        prefix.with_suffix(".prof.txt").write_text(prof)
    np.savez(prefix.with_suffix(".npz"), time=traj[0], theta=traj[1])
    prefix.with_suffix(".json").write_text(json.dumps(res, indent=1, default=_jsonable))
    sys.stdout.flush()
    return 0 if "error" not in res else 3


def _jsonable(x: object) -> object:
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        v = float(x)
        return v if math.isfinite(v) else None
    return str(x)


if __name__ == "__main__":
    code = worker(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    # The results are written: skip the interpreter teardown, where pythonfmu's runtime
    # can abort the process after several FMUs were freed.
    os._exit(code)
