"""The FMU backend of a slave: an FMI 2.0 co-simulation FMU through FMPy's ``FMU2Slave``,
with preallocated value-reference and value arrays and raw ctypes calls, so a step
costs one ``fmi2SetReal``/``fmi2SetInteger``, one ``fmi2DoStep`` and one
``fmi2GetReal``/``fmi2GetInteger`` (the slave abstraction:
:mod:`capsule_cosim.harness.master.slaves`).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from capsule_cosim.harness.master.slaves import ParamValue, Slave, SlaveError
from capsule_cosim.harness.master.variables import Variable, read_fmu_variables

FMI2_ERROR = 3
"""fmi2Status fmi2Error."""
FMI2_FATAL = 4
"""fmi2Status fmi2Fatal."""
LOGGED_ERROR = "the FMU logged an error"
"""The reason given for a value a Python FMU refuses (:meth:`FmuSlave._refusable`)."""


PYTHONFMU_LOADED = False
"""True once this process instantiated an FMU: pythonfmu's C++ runtime can abort the
interpreter at exit ("corrupted double-linked list" when several FMUs were freed), so the CLI then
ends the process with ``os._exit`` after flushing (see :func:`capsule_cosim.harness.cli.main.main`)."""


@dataclass(frozen=True)
class _Group:
    """Bound variables of one FMI type: their positions, value references, buffer, call."""

    kind: str
    index: list[int]
    refs: Any
    values: Any
    call: Any
    name: str
    count: Any
    """``len(index)`` as the ``c_size_t`` the call takes."""


class FmuSlave(Slave):
    """FMU backend: an FMI 2.0 co-simulation FMU through FMPy's ``FMU2Slave``.

    The FMU's log messages are collected (logging on); a failing call raises
    :class:`SlaveError` with the last messages.

    Parameters
    ----------
    name : str
        Instance name.
    fmu_path : Path
        The .fmu file.
    unzip_root : Path or None
        Where to extract it (a fresh temporary folder if None; removed at terminate).
    """

    def __init__(self, name: str, fmu_path: Path, unzip_root: Path | None = None) -> None:
        super().__init__(name)
        self.fmu_path = Path(fmu_path)
        self.md, self._variables, self._vr = read_fmu_variables(self.fmu_path)
        if self.md.coSimulation is None:
            raise SlaveError(name, math.nan, f"{self.fmu_path.name} does not support co-simulation")
        self._own_dir = unzip_root is None
        self._unzip_root = (
            Path(tempfile.mkdtemp(prefix=f"cosim-{name}-")) if unzip_root is None else unzip_root
        )
        self.messages: list[str] = []
        self.errors_logged = 0  # messages logged with status fmi2Error or fmi2Fatal
        self.fmu: Any = None
        self.exchange_library: Any = None
        """The binary as the exchange calls see it, once bound (:meth:`_exchange_library`)."""
        self._t = math.nan
        self._failed = False
        self._fatal = False

    @property
    def variables(self) -> Mapping[str, Variable]:
        return self._variables

    @property
    def python_fmu(self) -> bool:
        """Is the FMU's model Python code run by pythonfmu's runtime?"""
        return "pythonfmu" in str(self.md.generationTool or "").lower()

    def _exchange_library(self) -> Any:
        """The FMU's binary as the exchange calls see it: its own ``ctypes`` library
        object, so that FMPy's functions keep their argument types.

        A Python FMU's runtime takes the interpreter lock on every call; FMPy's
        ``CDLL`` releases it around the call, so each call would hand the lock over
        and back. Bound as a ``ctypes.PyDLL`` the call keeps it, and the runtime's
        ``PyGILState_Ensure`` finds it held (the FMU's own Python code still lets other
        threads, the step watchdog among them, run between its bytecodes). A native
        FMU is bound as a ``CDLL``: its code does not need the lock, and a step stuck in
        it must leave the watchdog's thread running.

        ``fmi2Set*``/``fmi2Get*`` have no declared argument types: the master passes
        them ctypes objects of the C types (the component as ``c_void_p``, the count
        as ``c_size_t``, the value-reference and value arrays), which ctypes hands on
        as they are instead of converting each argument on every call.
        ``fmi2DoStep`` keeps FMPy's argument types (its times are Python floats).
        """
        lib = self.fmu.dll
        kind = ctypes.PyDLL if self.python_fmu else ctypes.CDLL
        own = kind(lib._name, handle=lib._handle)
        for kind_name in ("Real", "Integer", "Boolean"):
            for name in (f"fmi2Set{kind_name}", f"fmi2Get{kind_name}"):
                getattr(own, name).restype = ctypes.c_int
        f, g = lib.fmi2DoStep, own.fmi2DoStep
        g.argtypes, g.restype = f.argtypes, f.restype
        return own

    def model_identifier(self) -> str:
        """The FMU's co-simulation model identifier."""
        return str(self.md.coSimulation.modelIdentifier)

    def _categories(self) -> list[str]:
        return [str(c.name) for c in (getattr(self.md, "logCategories", None) or [])]

    def _logger(
        self, env: Any, instance: bytes, status: int, category: bytes, message: bytes
    ) -> None:
        # The message is a printf format: without arguments "%%" stands for "%".
        text = message.decode("utf-8", "replace").replace("%%", "%") if message else ""
        self.messages.append(" ".join(text.split()))
        if status >= FMI2_ERROR:
            self.errors_logged += 1
        if len(self.messages) > 50:
            del self.messages[:-50]

    def _fail(self, what: str, exc: Exception, status: int | None = None) -> SlaveError:
        log = " | ".join(m for m in self.messages[-3:] if m)
        reason = " ".join(str(exc).split())
        detail = f"{what}: {reason}" + (f"; FMU log: {log}" if log else "; FMU logged nothing")
        self._failed = True
        if (getattr(exc, "status", None) if status is None else status) == FMI2_FATAL:
            self._fatal = True
        return SlaveError(self.name, self._t, detail)

    def _status_error(self, what: str, status: int) -> SlaveError:
        label = ["ok", "warning", "discard", "error", "fatal", "pending"][min(status, 5)]
        return self._fail(what, RuntimeError(f"status {status} ({label})"), status)

    def setup(self, start_values: Mapping[str, ParamValue], start_time: float) -> None:
        from fmpy import extract
        from fmpy.fmi2 import (
            FMU2Slave,
            defaultCallbacks,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        cwd = os.getcwd()
        try:
            unzip = extract(str(self.fmu_path), unzipdir=str(self._unzip_root / self.name))
            self._unzipdir = unzip
            self.fmu = FMU2Slave(
                guid=self.md.guid,
                unzipDirectory=unzip,
                modelIdentifier=self.model_identifier(),
                instanceName=self.name,
            )
        except Exception as exc:  # a missing or unloadable binary, a damaged archive
            raise SlaveError(
                self.name, math.nan, f"{self.fmu_path.name} cannot be loaded: {exc}"
            ) from exc
        finally:
            os.chdir(cwd)  # FMPy stays in the binary's folder when loading it fails
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._logger)
        cb.allocateMemory = defaultCallbacks.allocateMemory
        cb.freeMemory = defaultCallbacks.freeMemory
        # No FMPy logger proxy: with it the messages did not reach this callback. The
        # message arrives unformatted (printf arguments are not expanded).
        self._callbacks = cb  # keep alive
        global PYTHONFMU_LOADED
        PYTHONFMU_LOADED = True
        try:
            self.fmu.instantiate(callbacks=cb, loggingOn=True)
            # Error messages only: every category on would log each call. pythonfmu
            # logs an exception that escaped the slave (fmi2Fatal) under no category,
            # which only an empty category name lets through.
            cats: list[str] = [
                c for c in ("logStatusError", "logStatusFatal") if c in self._categories()
            ]
            if self.python_fmu:
                cats.append("")
            if cats:
                self.fmu.setDebugLogging(True, cats)
            self.fmu.setupExperiment(startTime=start_time)
            for k, v in start_values.items():
                self._set_one(k, v)
            self.fmu.enterInitializationMode()
        except Exception as exc:
            raise self._fail("initialisation", exc) from exc
        self._refusable("initialisation", self.fmu.exitInitializationMode)
        self._t = start_time

    def _refusable(self, what: str, call: Callable[[], object]) -> None:
        """Make ``call``, in which a Python FMU may refuse a value (its parameters at
        initialisation, a tuned value): a failure raises :class:`SlaveError` for ``what``.

        The adapter refuses with an error message, as an exception would be fmi2Fatal.
        The FMU's binary then returns fmi2Error, which FMPy raises; pythonfmu's loader
        alone (an FMU built without a C compiler) returns fmi2OK. Either way the message
        logged is the reason, given in the same words.
        """
        errors = self.errors_logged
        try:
            call()
        except Exception as exc:
            logged = self.errors_logged > errors and getattr(exc, "status", None) == FMI2_ERROR
            reason = RuntimeError(LOGGED_ERROR) if logged and self.python_fmu else exc
            raise self._fail(what, reason) from exc
        if self.errors_logged > errors:
            raise self._fail(what, RuntimeError(LOGGED_ERROR))

    def _set_one(self, name: str, value: ParamValue) -> None:
        var = self._variables[name]
        vr = [self._vr[name]]
        if var.type == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif var.type in ("Integer", "Enumeration"):
            self.fmu.setInteger(vr, [int(float(value))])
        elif var.type == "Boolean":
            truth = value if isinstance(value, bool) else str(value).lower() in ("true", "1", "1.0")
            self.fmu.setBoolean(vr, [bool(truth)])
        else:
            self.fmu.setString(vr, [str(value)])

    def bind(self, inputs: Sequence[str], outputs: Sequence[str]) -> None:
        super().bind(inputs, outputs)
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

        lib = self.exchange_library = self._exchange_library()
        self._c = ctypes.c_void_p(self.fmu.component)
        # FMI 2.0 type -> (C value type, setter, getter); Enumeration travels as Integer.
        kinds = {
            "Real": (fmi2Real, lib.fmi2SetReal, lib.fmi2GetReal),
            "Integer": (fmi2Integer, lib.fmi2SetInteger, lib.fmi2GetInteger),
            "Enumeration": (fmi2Integer, lib.fmi2SetInteger, lib.fmi2GetInteger),
            "Boolean": (fmi2Boolean, lib.fmi2SetBoolean, lib.fmi2GetBoolean),
        }

        def groups(names: Sequence[str], setter: bool) -> list[_Group]:
            out = []
            for kind in ("Real", "Integer", "Enumeration", "Boolean"):
                idx = [i for i, n in enumerate(names) if self._variables[n].type == kind]
                if not idx:
                    continue
                ctype, fset, fget = kinds[kind]
                vrs = (fmi2ValueReference * len(idx))(*[self._vr[names[i]] for i in idx])
                name = ("fmi2Set" if setter else "fmi2Get") + (
                    "Integer" if kind == "Enumeration" else kind
                )
                out.append(
                    _Group(
                        kind,
                        idx,
                        vrs,
                        (ctype * len(idx))(),
                        fset if setter else fget,
                        name,
                        ctypes.c_size_t(len(idx)),
                    )
                )
            return out

        for n in (*self.inputs, *self.outputs):
            if self._variables[n].type not in kinds:
                raise SlaveError(
                    self.name,
                    float("nan"),
                    f"variable {n}: type {self._variables[n].type} cannot be connected",
                )
        self._in_groups = groups(self.inputs, True)
        self._out_groups = groups(self.outputs, False)
        self._n_out = len(self.outputs)
        self._out_buf = [0.0] * self._n_out
        # All Real, in bound order (the common case): one slice copy instead of a loop.
        self._in_all_real = all(g.kind == "Real" for g in self._in_groups) and (
            not self._in_groups or self._in_groups[0].index == list(range(len(self.inputs)))
        )
        self._out_all_real = all(g.kind == "Real" for g in self._out_groups) and (
            not self._out_groups or self._out_groups[0].index == list(range(self._n_out))
        )
        self._fDoStep = lib.fmi2DoStep
        self.compile_calls()

    def compile_calls(self) -> None:
        """Fix the arguments of the common case, every input (output) Real in bound
        order: one call per exchange whose arguments are fixed but for the values (call
        again after replacing a group's function)."""
        g_in = self._in_groups[0] if self._in_all_real and len(self._in_groups) == 1 else None
        self._real_in = None if g_in is None else (g_in.call, g_in.count, g_in.refs, g_in.values)
        g_out = self._out_groups[0] if self._out_all_real and self._out_groups else None
        self._real_out = (
            None if g_out is None else (g_out.call, g_out.count, g_out.refs, g_out.values)
        )

    def set_inputs(self, values: Sequence[float]) -> None:
        c = self._c
        if self._real_in is not None:
            call, n, refs, arr = self._real_in
            arr[:] = values
            status = call(c, refs, n, arr)
            if status > 1:
                raise self._status_error("fmi2SetReal", status)
            return
        if self._in_all_real:
            for g in self._in_groups:
                g.values[:] = values
                status = g.call(c, g.refs, g.count, g.values)
                if status > 1:
                    raise self._status_error(g.name, status)
            return
        for g in self._in_groups:
            arr = g.values
            if g.kind == "Real":
                for j, i in enumerate(g.index):
                    arr[j] = values[i]
            elif g.kind == "Boolean":
                for j, i in enumerate(g.index):
                    arr[j] = 1 if values[i] else 0
            else:
                for j, i in enumerate(g.index):
                    arr[j] = int(values[i])
            status = g.call(c, g.refs, g.count, arr)
            if status > 1:
                raise self._status_error(g.name, status)

    def do_step(self, t: float, h: float) -> None:
        self._t = t
        self.beat += 1
        status = self._fDoStep(self._c, t, h, 1)
        self.beat += 1
        if status > 1:
            raise self._status_error("fmi2DoStep", status)

    def get_outputs(self) -> list[float]:
        c = self._c
        if self._real_out is not None:
            call, n, refs, arr = self._real_out
            status = call(c, refs, n, arr)
            if status > 1:
                raise self._status_error("fmi2GetReal", status)
            return arr[:]  # a new list of floats
        if self._out_all_real:
            if not self._out_groups:
                return []
            g = self._out_groups[0]
            status = g.call(c, g.refs, g.count, g.values)
            if status > 1:
                raise self._status_error(g.name, status)
            return g.values[:]  # a new list of floats
        out = self._out_buf
        for g in self._out_groups:
            arr = g.values
            status = g.call(c, g.refs, g.count, arr)
            if status > 1:
                raise self._status_error(g.name, status)
            for j, i in enumerate(g.index):
                out[i] = float(arr[j])
        return list(out)

    def set_value(self, name: str, value: float) -> None:
        # A refused tuned value keeps the old one: the refusal is the event's failure, as
        # the in-process backend's.
        self._refusable(f"setting {name}", partial(self._set_one, name, value))

    def get_value(self, name: str) -> float:
        var = self._variables[name]
        vr = [self._vr[name]]
        if var.type == "Real":
            return float(self.fmu.getReal(vr)[0])
        if var.type == "Boolean":
            return float(self.fmu.getBoolean(vr)[0])
        return float(self.fmu.getInteger(vr)[0])

    def terminate(self) -> None:
        if self.fmu is not None:
            # After a failure fmi2Terminate may crash (pythonfmu): only free the
            # instance. After fmi2Fatal pythonfmu has already released the instance's
            # Python objects, and fmi2FreeInstance would release them again (a crash):
            # the instance is left as it is.
            if not self._failed:
                with contextlib.suppress(Exception):
                    self.fmu.terminate()
            if not self._fatal:
                with contextlib.suppress(Exception):
                    self.fmu.freeInstance()
            self.fmu = None
        self.discard()

    def discard(self) -> None:
        """Remove the extraction folder (if this slave made it); the binary stays loaded."""
        if self._own_dir:
            shutil.rmtree(self._unzip_root, ignore_errors=True)
