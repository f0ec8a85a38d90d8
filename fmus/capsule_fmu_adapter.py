"""Generic pythonfmu adapter: exposes a :class:`components.base.Block` as an FMI 2.0 slave.

Each per-component script (``fmus/capsule_plant_fmu.py``, ...) subclasses
:class:`BlockSlave` and names its registry entry; this module registers the variables
from the registry / :class:`components.base.Port` metadata, copies values in and out,
delegates ``do_step`` to the Block and writes a complete model description. There is
no physics, estimation or control here.

Where the code comes from at run time
-------------------------------------
Inside an FMU built by :func:`capsule_cosim.harness.fmu.build.build_fmus` this module is stored as
``resources/capsule_fmu_adapter_<hash>.py`` (hash of the adapter and ``components``
sources) and the ``components`` package is stored under
``resources/capsule-cosim-bundle/`` (not importable by name from ``resources``). Each
instance imports that private copy under the alias ``_capsule_components_<n>``
(:func:`fmus.capsule_fmu_host.private_registry`), restoring whatever ``components`` the host had imported,
so two FMUs (or the host) never share a copy by accident. The slave script of a
user's Block (built by ``capsule-cosim build --component``) extends the registry its
slave sees with that Block (:meth:`BlockSlave.component_registry`,
``fmus/capsule_block_loader.py``). From the source tree
(``capsule_cosim.fmus.capsule_fmu_adapter``) the installed ``capsule_cosim.components``
package is used.

Errors
------
pythonfmu turns an exception escaping any callback into fmi2Fatal and uses log text as
a printf format. Every callback here therefore catches exceptions, logs them with
``%`` escaped (:func:`escape_log`) under ``logStatusError`` and ``do_step`` returns
False, which pythonfmu reports as fmi2Discard; the instance stays able to terminate
and be freed. A failed instance refuses further steps. ``KeyboardInterrupt`` and
``SystemExit`` are logged the same way, then propagate (fmi2Fatal, with their text).
A dependency the importing interpreter lacks fails fmi2Instantiate with one line
naming the module and what to set (:mod:`fmus.capsule_fmu_host`).

Instances that come and go
--------------------------
pythonfmu's loader (0.6.4 on) runs the script again on every fmi2Instantiate, keeps the
MRO list of each class it finds, adds ``resources`` to ``sys.path`` again and releases
a borrowed reference to the module dictionary: :class:`SlaveClass` and the slave undo
each. Getters and setters reach a :class:`SlaveState`, which does not refer back to the
slave, so a freed instance and its Block go at once, not at the next full collection.
The loader library stays mapped, and in a C host the interpreter stops before the
extension modules' static destructors run (:mod:`fmus.capsule_fmu_host`).
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import hashlib
import importlib
import re
import sys
import uuid
import weakref
from abc import ABCMeta
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, ClassVar
from xml.etree.ElementTree import Element, tostring

import pythonfmu
from pythonfmu import DefaultExperiment, Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Integer, Real


def _glue(module: str) -> ModuleType:
    """A module of the FMUs' glue (``fmus/<module>.py``): from the source tree, or this
    FMU's copy."""
    if __package__:
        return importlib.import_module(f".{module}", __package__)
    here = Path(__file__).resolve().parent
    return importlib.import_module(next(here.glob(f"{module}_*.py")).stem)


_host = _glue("capsule_fmu_host")
"""The process glue (:mod:`fmus.capsule_fmu_host`)."""
_desc = _glue("capsule_fmu_description")
"""The description's shared encodings (:mod:`fmus.capsule_fmu_description`)."""

BUNDLE_DIR = _host.BUNDLE_DIR
_GUARD_EACH_STEP = _host.EMBEDDED
"""In a host that is not Python, a step that imports an extension module must renew the
exit guard (:func:`fmus.capsule_fmu_host.guard_exit`); a Python host needs it only for
each new loader library, which comes with an instance, not with a step."""
registry_module = _host.registry_module

AUTHOR = "capsule-cosim developers"
LICENSE = "MIT"
VERSION = "0.1.0"


def escape_log(text: str) -> str:
    """``text`` with every ``%`` doubled: pythonfmu passes a message to the FMI logger as
    a printf format, which then prints it literally."""
    return text.replace("%", "%%")


_PYTHONFMU = tuple(int(n) for n in re.findall(r"\d+", pythonfmu.__version__)[:3])
LOADER_RELEASES_GLOBALS = _PYTHONFMU >= (0, 6, 4)
"""pythonfmu's loader releases a borrowed reference on every instantiate (0.6.4 to 0.7.0)."""

_SLAVE_CLASSES: dict[tuple[str, str], type] = {}
"""(module, qualified name) -> the slave class first defined under that name."""


class SlaveClass(ABCMeta):
    """Metaclass of the slaves in an FMU: a class statement run again returns the class
    first defined under its module and name; run by the loader (in a namespace not the
    module's) it also removes the other classes there and takes back the reference."""

    def __new__(
        mcls, name: str, bases: tuple[type, ...], namespace: dict[str, Any], **kwargs: Any
    ) -> SlaveClass:
        if __package__:
            return super().__new__(mcls, name, bases, namespace, **kwargs)
        caller = sys._getframe(1)
        if caller.f_locals is not caller.f_globals:
            if LOADER_RELEASES_GLOBALS:
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(caller.f_globals))
            for key in [k for k, v in caller.f_locals.items() if isinstance(v, type)]:
                del caller.f_locals[key]
        class_key = (str(namespace.get("__module__", "")), str(namespace.get("__qualname__", name)))
        if class_key not in _SLAVE_CLASSES:
            _SLAVE_CLASSES[class_key] = super().__new__(mcls, name, bases, namespace, **kwargs)
        return _SLAVE_CLASSES[class_key]  # type: ignore[return-value]


class SlaveState:
    """What the FMI getters and setters of one instance reach: the parameter values, the
    inputs ``u`` and outputs ``y`` (the Block's own dictionaries once it is built), the
    Block, and a weak reference to the slave (for logging)."""

    __slots__ = ("block", "owner", "params", "u", "y")

    def __init__(self, owner: BlockSlave) -> None:
        self.owner = weakref.ref(owner)
        self.block: Any = None
        self.params: dict[str, Any] = {}
        self.u: dict[str, float] = {}
        self.y: dict[str, float] = {}


_UNPLANNED = object()
"""A list of value references not yet looked at by :meth:`BlockSlave._plan`."""


def _get(state: SlaveState, field: str, name: str) -> Any:
    return getattr(state, field)[name]


def _set_param(state: SlaveState, name: str, value: Any) -> None:
    if state.block is not None:
        # A running Block takes a tunable parameter between steps, checked as at its
        # construction; any other is fixed, and a refused value leaves the old one.
        try:
            state.block.tune(name, value)
        except ValueError as exc:
            if (owner := state.owner()) is not None:
                field = next(f for f in owner.param_fields if f.name == name)
                tunable = owner.ctype.variability(field) == "tunable"
                text = str(exc) if tunable else f"parameter {name} is fixed after initialization"
                owner.log(
                    escape_log(f"{owner.component}: {text}"),
                    Fmi2Status.error if tunable else Fmi2Status.warning,
                )
            return
    state.params[name] = value


def _set_input(state: SlaveState, name: str, value: float) -> None:
    state.u[name] = float(value)


def _in_state(field: str) -> Any:
    """An attribute of the slave kept in its :class:`SlaveState`."""
    return property(lambda s: getattr(s._state, field), lambda s, v: setattr(s._state, field, v))


if TYPE_CHECKING:
    from .capsule_fmu_description import VarInfo
else:
    VarInfo = _desc.VarInfo


def _frozen_dataclass(obj: object) -> bool:
    params = getattr(type(obj), "__dataclass_params__", None)
    return bool(params is not None and params.frozen)


class BlockSlave(Fmi2Slave, metaclass=SlaveClass):
    """FMI 2.0 co-simulation slave delegating to one registry component.

    Subclasses set :attr:`component` (the registry name, which is also the class name
    and thus the FMU model identifier); a user's Block's script also extends
    :meth:`component_registry`. Variables: every FMI parameter of the component
    (causality parameter, variability fixed or, for a field declared so, tunable;
    initial exact), its inputs
    (continuous Real / discrete Integer, initial exact) and outputs (initial
    calculated; continuous for the plant and driver, discrete for sampled blocks).
    The Block is built from the parameter values in ``exit_initialization_mode``.
    """

    component: ClassVar[str] = ""
    preview_initial_outputs: ClassVar[bool] = True
    """In Initialization Mode, read the outputs off a Block built from the parameters set
    so far (False for a Block whose construction reaches outside the process)."""
    author = AUTHOR
    license = LICENSE
    version = VERSION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)

    params = _in_state("params")
    block = _in_state("block")
    _u = _in_state("u")
    _y = _in_state("y")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._state = SlaveState(self)
        if not __package__:
            # pythonfmu finds the slave class through the module's source file: forget
            # the script module so the next instantiate (possibly of a re-extracted copy
            # whose first folder was deleted) imports the script from its own resources.
            sys.modules.pop(type(self).__module__, None)
            if self.resources and sys.path.count(self.resources) > 1:  # one per instance
                first = sys.path.index(self.resources) + 1
                sys.path[first:] = [p for p in sys.path[first:] if p != self.resources]
            _host.pin_library(self.resources, self.component)
            _host.add_builder_site_packages(self.resources)
        try:
            self.registry = self.component_registry()
        except ImportError as exc:
            message = _host.missing_dependency(self.component, exc)
            if message is None:
                raise
            _host.report(message)
            raise ImportError(message) from None
        finally:
            _host.guard_exit()
        self.ctype = self.registry.COMPONENTS[self.component]
        block_cls = self.ctype.block
        self.sampled = block_cls.SAMPLE_RATE_ATTR is not None
        self.info: list[VarInfo] = []
        self.param_fields = self.ctype.fmi_parameters()
        self.params = {f.name: f.default for f in self.param_fields}
        self.block = None
        self.failed: str | None = None
        self._u = {p.name: float(p.start) for p in block_cls.INPUTS}
        self._y = {p.name: float(p.start) for p in block_cls.OUTPUTS}
        self._start_time = 0.0
        self._time = 0.0
        """Where the next step starts (s): the start time, then each step's end."""
        self._initializing = False
        self._preview_key: tuple[tuple[str, Any], ...] | None = None
        self._plans: tuple[dict[tuple[int, ...], Any], ...] = ({}, {}, {}, {})
        """Exchange plans of get_real, set_real, get_integer, set_integer (:meth:`_plan`)."""
        for f in self.param_fields:
            self._register_parameter(f)
        for p in block_cls.INPUTS:
            self._register_port(p, Fmi2Causality.input)
        for p in block_cls.OUTPUTS:
            self._register_port(p, Fmi2Causality.output)

    def component_registry(self) -> ModuleType:
        """The registry holding :attr:`component` (a user component's script adds it)."""
        return registry_module(self.resources, self.component)

    # --- registration ---------------------------------------------------------------
    def _register_parameter(self, f: dataclasses.Field[Any]) -> None:
        name = f.name
        integer = f.type in ("int", int)
        unit = "" if integer else str(f.metadata.get("unit") or "1")
        source = f.metadata.get("source", "")
        desc = str(f.metadata.get("description", name))
        if source:
            desc = f"{desc} [{source}]"
        cls: type[Real] | type[Integer] = Integer if integer else Real
        getter: Callable[[], Any] = partial(_get, self._state, "params", name)
        setter: Callable[[Any], None] = partial(_set_param, self._state, name)
        var = cls(
            name,
            causality=Fmi2Causality.parameter,
            variability=Fmi2Variability[self.ctype.variability(f)],
            initial=Fmi2Initial.exact,
            description=desc,
            getter=getter,
            setter=setter,
        )
        self.register_variable(var, nested=False)
        disp = _desc.display_unit(unit)
        low, high = f.metadata.get("low"), f.metadata.get("high")
        self.info.append(VarInfo(name, cls.__name__, unit, "parameter", disp, low, high))

    def _register_port(self, p: Any, causality: Fmi2Causality) -> None:
        name = p.name
        integer = p.kind == "Integer"
        cls: type[Real] | type[Integer] = Integer if integer else Real
        if causality == Fmi2Causality.input:
            variability = Fmi2Variability.discrete if integer else Fmi2Variability.continuous
            initial: Fmi2Initial | None = None  # FMI 2.0: not given for inputs
            getter: Callable[[], Any] = partial(_get, self._state, "u", name)
            setter: Callable[[Any], None] | None = partial(_set_input, self._state, name)
        else:
            continuous = not integer and not self.sampled
            variability = Fmi2Variability.continuous if continuous else Fmi2Variability.discrete
            initial = Fmi2Initial.calculated
            getter = partial(_get, self._state, "y", name)
            setter = None
        var = cls(
            name,
            causality=causality,
            variability=variability,
            initial=initial,
            description=p.description,
            getter=getter,
            setter=setter,
        )
        self.register_variable(var, nested=False)
        unit = "" if integer else p.unit
        disp = p.display_unit or _desc.display_unit(unit)
        self.info.append(VarInfo(name, cls.__name__, unit, causality.name, disp))

    # --- exchange -------------------------------------------------------------------
    # An importer exchanges the same value references at every step. pythonfmu's
    # getters and setters look up and type-check each variable and call its accessor;
    # here a list of value references that are all outputs (for a get) or all inputs
    # (for a set) of the one type is resolved once to the port names, and the values
    # then move between the Block's dictionaries and the lists in one pass, converted
    # as pythonfmu converts them. Anything else (parameters, a mixed or wrong list)
    # takes pythonfmu's own path, with its checks and errors.
    _KINDS = (
        (Real, Fmi2Causality.output),
        (Real, Fmi2Causality.input),
        (Integer, Fmi2Causality.output),
        (Integer, Fmi2Causality.input),
    )

    def _plan(self, which: int, key: tuple[int, ...]) -> tuple[str, ...] | None:
        """The port names of ``key`` if all are of exchange kind ``which``; else None."""
        var_type, causality = self._KINDS[which]
        found = [self.vars.get(vr) for vr in key]
        names = None
        if all(type(v) is var_type and v.causality == causality for v in found):
            names = tuple(v.name for v in found)
        self._plans[which][key] = names
        return names

    def _names(self, which: int, vrs: list[int]) -> tuple[str, ...] | None:
        """The planned port names of ``vrs`` for exchange kind ``which`` (None: not planned)."""
        key = tuple(vrs)
        names = self._plans[which].get(key, _UNPLANNED)
        return self._plan(which, key) if names is _UNPLANNED else names

    def get_real(self, vrs: list[int]) -> list[float]:
        if self._initializing and self._state.block is None:
            self._preview_outputs()
        names = self._names(0, vrs)
        if names is None:
            return super().get_real(vrs)
        return list(map(float, map(self._state.y.__getitem__, names)))

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        names = self._names(1, vrs)
        if names is None:
            super().set_real(vrs, values)
        else:
            self._state.u.update(zip(names, map(float, values), strict=True))

    def get_integer(self, vrs: list[int]) -> list[int]:
        if self._initializing and self._state.block is None:
            self._preview_outputs()
        names = self._names(2, vrs)
        if names is None:
            return super().get_integer(vrs)
        return list(map(int, map(self._state.y.__getitem__, names)))

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        names = self._names(3, vrs)
        if names is None:
            super().set_integer(vrs, values)
        else:
            self._state.u.update(zip(names, map(float, values), strict=True))

    # --- FMI callbacks ----------------------------------------------------------------
    def _fail(self, where: str, exc: BaseException) -> None:
        self.failed = f"{where}: {type(exc).__name__}: {exc}"
        self.log(escape_log(f"{self.component} {self.failed}"), Fmi2Status.error)

    def _make_block(self) -> None:
        block = self.ctype.make(**self.params)
        block.u.update(self._u)
        block.check_start(self._start_time)
        self._u = block.u
        self._y = block.y
        self.block = block

    def setup_experiment(
        self, start_time: float, stop_time: float | None = None, tolerance: float | None = None
    ) -> None:
        """Keep the start time (s): the Block checks its start inputs at that instant, and
        the first step starts there."""
        self._start_time = self._time = float(start_time)

    def enter_initialization_mode(self) -> None:
        """Initialization Mode: the outputs read from now on are the initial ones."""
        self._initializing = True

    def _preview_outputs(self) -> None:
        """The initial outputs (InitialUnknowns: they depend on the parameters only) of a
        Block built from the parameters set so far, as fmi2GetReal/fmi2GetInteger must
        give them in Initialization Mode; the start values where the Block refuses the
        parameters (the refusal is reported at fmi2ExitInitializationMode)."""
        if not self.preview_initial_outputs:
            return
        key = tuple(self.params.items())
        if key == self._preview_key:
            return
        self._preview_key = key
        outputs = {p.name: float(p.start) for p in self.ctype.block.OUTPUTS}
        try:
            block = self.ctype.make(**self.params)
            outputs.update((name, block.y[name]) for name in outputs)
        except Exception:
            pass
        finally:
            _host.guard_exit()
        self._state.y.update(outputs)

    def exit_initialization_mode(self) -> None:
        """Build the Block from the parameter values (errors are logged, not raised)."""
        self._initializing = False
        try:
            self._make_block()
            # a host may set other values after a refusal and try again, as with the
            # native FMUs: the instance then steps
            self.failed = None
        except BaseException as exc:
            self._fail("initialization", exc)
            if not isinstance(exc, Exception):
                raise
        finally:
            _host.guard_exit()

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance the Block from ``current_time`` over ``step_size`` (s).

        Returns
        -------
        bool
            True on success; False (fmi2Discard, error logged) if the step failed.
        """
        if self.failed is not None:
            # the failure itself was logged when it happened: name it, do not repeat it
            text = f"{self.component}: not stepped, instance failed before this step"
            self.log(escape_log(text), Fmi2Status.error)
            return False
        try:
            if not _desc.step_starts_at(current_time, self._time):
                raise ValueError(
                    f"invalid step t = {current_time:.15g} s: the instance is at {self._time:.15g} s"
                )
            if self._state.block is None:
                self._make_block()
            self._state.block.do_step(current_time, step_size)
            self._time = current_time + step_size
        except BaseException as exc:
            self._fail(f"do_step at t = {current_time!r} s", exc)
            if not isinstance(exc, Exception):
                raise
            return False
        finally:
            if _GUARD_EACH_STEP:
                _host.guard_exit()  # cheap unless this step imported modules (lazy imports)
        return True

    def terminate(self) -> None:
        """Nothing to release (the Block holds no external resources)."""

    # --- FMU state ------------------------------------------------------------------
    @classmethod
    def supports_state(cls, registry: ModuleType) -> bool:
        """True when the Block's whole internal state can be copied (``copy.deepcopy``).

        The MPC holds a live OSQP workspace (warm start, adapted rho) that cannot be
        copied, so its FMU declares ``canGetAndSetFMUstate="false"``.
        """
        try:
            copy.deepcopy(registry.COMPONENTS[cls.component].make())
        except Exception:
            return False
        return True

    def _snapshot(self, block: Any) -> Any:
        memo: dict[int, Any] = {}
        for attr in ("params", "model"):
            shared = getattr(block, attr, None)
            if shared is not None and _frozen_dataclass(shared):
                memo[id(shared)] = shared  # immutable: share, do not copy
        return copy.deepcopy(block, memo)

    def _get_fmu_state(self) -> dict[str, Any]:
        """Whole state: parameters, inputs, the Block with all its internal state."""
        block = None if self.block is None else self._snapshot(self.block)
        return {
            "params": dict(self.params),
            "u": dict(self._u),
            "y": dict(self._y),
            "block": block,
            "failed": self.failed,
            "time": self._time,
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`_get_fmu_state` (the snapshot stays reusable)."""
        self.params = dict(state["params"])
        self.failed = state["failed"]
        self._time = state["time"]
        if state["block"] is None:
            self.block = None
            self._u = dict(state["u"])
            self._y = dict(state["y"])
        else:
            self.block = self._snapshot(state["block"])
            self._u = self.block.u
            self._y = self.block.y

    # --- model description ------------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """Model description: pythonfmu's, completed for importers.

        Adds UnitDefinitions, ``unit``/``displayUnit`` on every Real, Outputs and
        InitialUnknowns with ``dependencies``, sets the capability flags that are
        implemented, drops the generation time and derives the GUID from the content
        (deterministic builds).
        """
        options = {
            "needsExecutionTool": "true",
            "canHandleVariableCommunicationStepSize": "true",
            "canInterpolateInputs": "false",
            "canBeInstantiatedOnlyOncePerProcess": "false",
            "canGetAndSetFMUstate": "true" if self.supports_state(self.registry) else "false",
            "canSerializeFMUstate": "false",
        }
        options.update(model_options or {})
        root = super().to_xml(options)
        root.set("description", self.ctype.description)
        root.attrib.pop("generationDateAndTime", None)
        root.set("guid", "{00000000-0000-0000-0000-000000000000}")

        children = list(root)
        cosim = root.find("CoSimulation")
        assert cosim is not None
        units = _desc.unit_definitions(v.unit for v in self.info if v.kind == "Real")
        root.insert(children.index(cosim) + 1, units)

        model_vars = root.find("ModelVariables")
        assert model_vars is not None
        starts = {v.name: getattr(v, "start", None) for v in self.vars.values()}
        for sv, info in zip(model_vars, self.info, strict=True):
            assert sv.get("name") == info.name
            typed = sv[0]
            if info.kind == "Real":
                # pythonfmu writes 16 significant digits, short of a double's 17.
                start = starts.get(info.name)
                if typed.get("start") is not None and start is not None:
                    typed.set("start", _desc.value_text("Real", start))
                typed.set("unit", info.unit)
                if info.display_unit:
                    typed.set("displayUnit", info.display_unit)
            for attr, text in _desc.range_attributes(info.kind, info.low, info.high).items():
                typed.set(attr, text)

        structure = root.find("ModelStructure")
        assert structure is not None
        for child in list(structure):
            structure.remove(child)
        _desc.model_structure(structure, [v.causality for v in self.info])

        digest = hashlib.sha256(tostring(root, encoding="utf-8")).hexdigest()
        root.set("guid", "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, digest)) + "}")
        return root
