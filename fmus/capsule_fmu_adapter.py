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
(:func:`private_registry`), restoring whatever ``components`` the host had imported,
so two FMUs (or the host) never share a copy by accident. From the source tree
(``capsule_cosim.fmus.capsule_fmu_adapter``) the installed ``capsule_cosim.components``
package is used.

Errors
------
pythonfmu turns an exception escaping any callback into fmi2Fatal and uses log text as
a printf format. Every callback here therefore catches exceptions, logs them with
``%`` escaped (:func:`escape_log`) under ``logStatusError`` and ``do_step`` returns
False, which pythonfmu reports as fmi2Discard; the instance stays able to terminate
and be freed. A failed instance refuses further steps.
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import hashlib
import importlib
import math
import os
import sys
import threading
import uuid
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar
from xml.etree.ElementTree import Element, SubElement, tostring

from pythonfmu import DefaultExperiment, Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Integer, Real

BUNDLE_DIR = "capsule-cosim-bundle"
"""Folder of ``resources/`` holding the private ``components`` copy (not a module name)."""

AUTHOR = "capsule-cosim developers"
LICENSE = "MIT"
VERSION = "0.1.0"

DEG_PER_RAD = 180.0 / math.pi

UNIT_BASE: dict[str, dict[str, int]] = {
    "1": {},
    "rad": {"rad": 1},
    "rad2": {"rad": 2},
    "rad/s": {"rad": 1, "s": -1},
    "rad2/s2": {"rad": 2, "s": -2},
    "m/s2": {"m": 1, "s": -2},
    "A": {"A": 1},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "H": {"kg": 1, "m": 2, "s": -2, "A": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "1/rad2": {"rad": -2},
    "s2/rad2": {"s": 2, "rad": -2},
    "1/A2": {"A": -2},
}
"""SI base-unit exponents of the units used by the components (FMI 2.0 BaseUnit).

A unit missing here (e.g. ``rad/s/sqrt(s)``, not integer exponents) is declared
without a BaseUnit, which FMI 2.0 allows.
"""

DISPLAY_UNITS: dict[str, tuple[str, float]] = {"rad": ("deg", DEG_PER_RAD)}
"""unit -> (display unit, factor): display value = factor * value."""

_LOAD_LOCK = threading.Lock()
_PRIVATE: dict[str, ModuleType] = {}
"""Bundle folder -> its privately imported ``components.registry``."""


def escape_log(text: str) -> str:
    """Make ``text`` safe as the printf format pythonfmu passes to the FMI logger.

    Parameters
    ----------
    text : str
        Message.

    Returns
    -------
    str
        ``text`` with every ``%`` doubled, so the logger prints it literally.
    """
    return text.replace("%", "%%")


def private_registry(bundle: Path) -> ModuleType:
    """Import the ``components`` package found in ``bundle`` under a private alias.

    The host's ``components`` modules (if any) are set aside during the import and put
    back afterwards; the fresh modules are renamed ``_capsule_components_<n>.*`` in
    ``sys.modules``. The result is cached per bundle folder, so every instance of an
    FMU extracted to one folder shares one copy, and a re-extracted FMU gets a fresh one.

    Parameters
    ----------
    bundle : Path
        Folder containing the ``components`` package.

    Returns
    -------
    ModuleType
        The private ``components.registry`` module.
    """
    key = str(bundle.resolve())
    with _LOAD_LOCK:
        if key in _PRIVATE:
            return _PRIVATE[key]
        alias = (
            f"_capsule_components_{len(_PRIVATE)}_{hashlib.sha256(key.encode()).hexdigest()[:8]}"
        )

        def ours(name: str) -> bool:
            return name == "components" or name.startswith("components.")

        saved = {n: m for n, m in sys.modules.items() if ours(n)}
        for n in saved:
            del sys.modules[n]
        sys.path.insert(0, key)
        try:
            registry = importlib.import_module("components.registry")
        finally:
            sys.path.remove(key)
            fresh = {n: m for n, m in sys.modules.items() if ours(n)}
            for n, m in fresh.items():
                del sys.modules[n]
                sys.modules[alias + n[len("components") :]] = m
            sys.modules.update(saved)
        _PRIVATE[key] = registry
        return registry


def pin_library(resources: str | None, model: str) -> bool:
    """Keep this FMU's loader library mapped until process exit (Linux).

    Unloading pythonfmu's binary while Python runs (an importer's ``dlclose`` after
    fmi2FreeInstance) aborted processes holding several FMUs ("corrupted double-linked
    list"). Re-opening the already loaded library with ``RTLD_NOLOAD | RTLD_NODELETE``
    turns every later ``dlclose`` of it into a no-op; nothing else changes.

    Parameters
    ----------
    resources : str or None
        The instance's resources folder.
    model : str
        Model identifier (the binary's file name).

    Returns
    -------
    bool
        True if the library was pinned.
    """
    if not sys.platform.startswith("linux") or not resources:
        return False
    lib = Path(resources).parent / "binaries" / "linux64" / f"{model}.so"
    if not lib.is_file():
        return False
    try:
        ctypes.CDLL(str(lib), mode=os.RTLD_NOLOAD | os.RTLD_NODELETE)
    except OSError:
        return False
    return True


def registry_module(resources: str | None) -> ModuleType:
    """The registry this adapter uses: the FMU's private copy, or the installed one.

    Parameters
    ----------
    resources : str or None
        The instance's resources folder (given by the FMU loader).

    Returns
    -------
    ModuleType
        A ``components.registry`` module.
    """
    if not __package__ and resources and (Path(resources) / BUNDLE_DIR).is_dir():
        return private_registry(Path(resources) / BUNDLE_DIR)
    return importlib.import_module("capsule_cosim.components.registry")


@dataclasses.dataclass(frozen=True)
class VarInfo:
    """What the model description needs about one registered variable.

    Attributes
    ----------
    name, kind, unit, causality : str
        Variable name, 'Real' or 'Integer', unit ('' for Integer), FMI causality.
    display_unit : str or None
        Display unit.
    """

    name: str
    kind: str
    unit: str
    causality: str
    display_unit: str | None


def _frozen_dataclass(obj: object) -> bool:
    params = getattr(type(obj), "__dataclass_params__", None)
    return bool(params is not None and params.frozen)


class BlockSlave(Fmi2Slave):
    """FMI 2.0 co-simulation slave delegating to one registry component.

    Subclasses set :attr:`component` (the registry name, which is also the class name
    and thus the FMU model identifier). Variables: every FMI parameter of the
    component (causality parameter, variability fixed, initial exact), its inputs
    (continuous Real / discrete Integer, initial exact) and outputs (initial
    calculated; continuous for the plant and driver, discrete for sampled blocks).
    The Block is built from the parameter values in ``exit_initialization_mode``.
    """

    component: ClassVar[str] = ""
    author = AUTHOR
    license = LICENSE
    version = VERSION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if __package__ != "fmus":
            # pythonfmu finds the slave class through the module's source file: forget
            # the script module so the next instantiate (possibly of a re-extracted copy
            # whose first folder was deleted) imports the script from its own resources.
            sys.modules.pop(type(self).__module__, None)
            pin_library(self.resources, self.component)
        self.registry = registry_module(self.resources)
        self.ctype = self.registry.COMPONENTS[self.component]
        block_cls = self.ctype.block
        self.sampled = block_cls.SAMPLE_RATE_ATTR is not None
        self.info: list[VarInfo] = []
        self.param_fields = self.ctype.fmi_parameters()
        self.params: dict[str, float] = {f.name: f.default for f in self.param_fields}
        self.block: Any = None
        self.failed: str | None = None
        self._u: dict[str, float] = {p.name: float(p.start) for p in block_cls.INPUTS}
        self._y: dict[str, float] = {p.name: float(p.start) for p in block_cls.OUTPUTS}
        for f in self.param_fields:
            self._register_parameter(f)
        for p in block_cls.INPUTS:
            self._register_port(p, Fmi2Causality.input)
        for p in block_cls.OUTPUTS:
            self._register_port(p, Fmi2Causality.output)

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
        getter: Callable[[], Any] = partial(self._get_param, name)
        setter: Callable[[Any], None] = partial(self._set_param, name)
        var = cls(
            name,
            causality=Fmi2Causality.parameter,
            variability=Fmi2Variability.fixed,
            initial=Fmi2Initial.exact,
            description=desc,
            getter=getter,
            setter=setter,
        )
        self.register_variable(var, nested=False)
        disp = DISPLAY_UNITS.get(unit, (None, 1.0))[0]
        self.info.append(VarInfo(name, cls.__name__, unit, "parameter", disp))

    def _register_port(self, p: Any, causality: Fmi2Causality) -> None:
        name = p.name
        integer = p.kind == "Integer"
        cls: type[Real] | type[Integer] = Integer if integer else Real
        if causality == Fmi2Causality.input:
            variability = Fmi2Variability.discrete if integer else Fmi2Variability.continuous
            initial: Fmi2Initial | None = None  # FMI 2.0: not given for inputs
            getter: Callable[[], Any] = partial(self._get_input, name)
            setter: Callable[[Any], None] | None = partial(self._set_input, name)
        else:
            continuous = not integer and not self.sampled
            variability = Fmi2Variability.continuous if continuous else Fmi2Variability.discrete
            initial = Fmi2Initial.calculated
            getter = partial(self._get_output, name)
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
        disp = p.display_unit or DISPLAY_UNITS.get(unit, (None, 1.0))[0]
        self.info.append(VarInfo(name, cls.__name__, unit, causality.name, disp))

    def _get_param(self, name: str) -> Any:
        return self.params[name]

    def _get_input(self, name: str) -> float:
        return self._u[name]

    def _set_input(self, name: str, value: float) -> None:
        self._u[name] = float(value)

    def _get_output(self, name: str) -> float:
        return self._y[name]

    def _set_param(self, name: str, value: Any) -> None:
        if self.block is not None:
            self.log(
                escape_log(f"{self.component}: parameter {name} is fixed after initialization"),
                Fmi2Status.warning,
            )
            return
        self.params[name] = value

    # --- FMI callbacks ----------------------------------------------------------------
    def _fail(self, where: str, exc: BaseException) -> None:
        self.failed = f"{where}: {type(exc).__name__}: {exc}"
        self.log(escape_log(f"{self.component} {self.failed}"), Fmi2Status.error)

    def _make_block(self) -> None:
        block = self.ctype.make(**self.params)
        block.u.update(self._u)
        self._u = block.u
        self._y = block.y
        self.block = block

    def exit_initialization_mode(self) -> None:
        """Build the Block from the parameter values (errors are logged, not raised)."""
        try:
            self._make_block()
        except Exception as exc:
            self._fail("initialization", exc)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance the Block from ``current_time`` over ``step_size`` (s).

        Returns
        -------
        bool
            True on success; False (fmi2Discard, error logged) if the step failed.
        """
        if self.failed is not None:
            self.log(
                escape_log(f"{self.component}: not stepped, instance failed ({self.failed})"),
                Fmi2Status.error,
            )
            return False
        try:
            if self.block is None:
                self._make_block()
            self.block.do_step(current_time, step_size)
        except Exception as exc:
            self._fail(f"do_step at t = {current_time!r} s", exc)
            return False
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
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`_get_fmu_state` (the snapshot stays reusable)."""
        self.params = dict(state["params"])
        self.failed = state["failed"]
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
        units = Element("UnitDefinitions")
        for unit in sorted({v.unit for v in self.info if v.kind == "Real"}):
            u = SubElement(units, "Unit", name=unit)
            base = UNIT_BASE.get(unit)
            if base is not None:
                SubElement(u, "BaseUnit", {k: str(e) for k, e in base.items()})
            if unit in DISPLAY_UNITS:
                name, factor = DISPLAY_UNITS[unit]
                SubElement(u, "DisplayUnit", name=name, factor=repr(factor))
        root.insert(children.index(cosim) + 1, units)

        model_vars = root.find("ModelVariables")
        assert model_vars is not None
        for sv, info in zip(model_vars, self.info, strict=True):
            assert sv.get("name") == info.name
            typed = sv[0]
            if info.kind == "Real":
                typed.set("unit", info.unit)
                if info.display_unit:
                    typed.set("displayUnit", info.display_unit)

        structure = root.find("ModelStructure")
        assert structure is not None
        for child in list(structure):
            structure.remove(child)
        outs = [i + 1 for i, v in enumerate(self.info) if v.causality == "output"]
        params = " ".join(str(i + 1) for i, v in enumerate(self.info) if v.causality == "parameter")
        out_node = SubElement(structure, "Outputs")
        for index in outs:
            # No direct feedthrough: outputs change only in doStep.
            SubElement(out_node, "Unknown", index=str(index), dependencies="")
        init_node = SubElement(structure, "InitialUnknowns")
        for index in outs:
            # Initial output values are computed from the parameters only.
            SubElement(init_node, "Unknown", index=str(index), dependencies=params)

        digest = hashlib.sha256(tostring(root, encoding="utf-8")).hexdigest()
        root.set("guid", "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, digest)) + "}")
        return root
