"""The variables of a component's model: an FMU's (modelDescription.xml) or a registry Block's.

:class:`Variable` is what the loader and the slaves need of one variable: name,
causality, type, declared start value, declared range (FMI ``min``/``max``, or a
registry parameter's accepted range), unit and variability.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from fmpy import read_model_description

from capsule_cosim.components.registry import ComponentType


@dataclass(frozen=True)
class Variable:
    """One variable of a slave's model.

    Attributes
    ----------
    name : str
        Variable name.
    causality : str
        'input', 'output', 'parameter' (FMI 2.0 causality; 'local' etc. also possible).
    type : str
        'Real', 'Integer', 'Boolean' or 'String'.
    start : float or None
        Declared start value, if any.
    min, max : float or None
        Declared range (FMI ``min``/``max``, inclusive; None: unbounded).
    min_open : bool
        The lower bound itself is refused (registry parameters declared ``low_open``).
    unit : str or None
        Declared unit of a Real (FMI ``unit``, or the ``unit`` of its declared type);
        None: none declared.
    variability : str or None
        FMI 2.0 variability ('fixed', 'tunable', 'continuous', ...); None: not known.
    """

    name: str
    causality: str
    type: str
    start: float | None = None
    min: float | None = None
    max: float | None = None
    min_open: bool = False
    unit: str | None = None
    variability: str | None = None

    def range_error(self, value: float) -> str | None:
        """Why ``value`` is outside the declared range (None when it is inside)."""
        low = self.min
        high = self.max
        if low is not None and (value < low or (self.min_open and value == low)):
            return f"below the minimum {'>' if self.min_open else '>='} {low:g}"
        if high is not None and value > high:
            return f"above the maximum <= {high:g}"
        return None


def block_variables(ctype: ComponentType) -> dict[str, Variable]:
    """The variables of a registry component (inputs, outputs, FMI parameters).

    Units are those its FMU declares (:mod:`fmus.capsule_fmu_adapter`): a Real's own,
    '1' for a parameter without one, none for an Integer. Its parameters are fixed or
    tunable, as in its FMU.
    """
    out: dict[str, Variable] = {}
    for causality, ports in (("input", ctype.block.INPUTS), ("output", ctype.block.OUTPUTS)):
        for p in ports:
            unit = p.unit if p.kind == "Real" else None
            out[p.name] = Variable(p.name, causality, p.kind, float(p.start), unit=unit)
    for f in ctype.fmi_parameters():
        kind = "Integer" if f.type in ("int", int) else "Real"
        default = f.default
        start = float(default) if isinstance(default, (int, float)) else None
        low, high = f.metadata.get("low"), f.metadata.get("high")
        out[f.name] = Variable(
            f.name,
            "parameter",
            kind,
            start,
            None if low is None else float(low),
            None if high is None else float(high),
            bool(f.metadata.get("low_open", False)),
            str(f.metadata.get("unit") or "1") if kind == "Real" else None,
            ctype.variability(f),
        )
    return out


def _bound(text: Any) -> float | None:
    try:
        return None if text is None else float(text)
    except (TypeError, ValueError):
        return None


def _declared_version(fmu_path: Path) -> str | None:
    """The ``fmiVersion`` attribute of an FMU's ``modelDescription.xml`` (None: not found)."""
    try:
        with zipfile.ZipFile(fmu_path) as zf, zf.open("modelDescription.xml") as fh:
            _, root = next(ElementTree.iterparse(fh, events=("start",)))  # the root only
    except (OSError, KeyError, StopIteration, zipfile.BadZipFile, ElementTree.ParseError):
        return None
    return root.get("fmiVersion")


def _require_fmi2(version: str | None) -> None:
    """Refuse an FMU that declares another FMI version than 2.0."""
    if version is not None and version != "2.0":
        raise ValueError(f"it is an FMI {version} FMU; FMI 2.0 co-simulation FMUs are supported")


def read_fmu_variables(fmu_path: Path) -> tuple[Any, dict[str, Variable], dict[str, int]]:
    """The variables of an FMU, read from its ``modelDescription.xml``.

    Parameters
    ----------
    fmu_path : Path
        The .fmu file.

    Returns
    -------
    model_description : fmpy.model_description.ModelDescription
        FMPy's reading of the model description (not validated against the schema).
    variables : dict of str to Variable
        Every model variable by name; ``start`` is the declared start value of a Real,
        Integer or Boolean variable (Boolean as 0.0 or 1.0), else None; ``min`` and
        ``max`` its declared range (or its declared type's), ``unit`` likewise.
    value_references : dict of str to int
        The FMI value reference of each variable.

    Raises
    ------
    ValueError
        The FMU declares another FMI version than 2.0.
    """
    try:
        md = read_model_description(str(fmu_path), validate=False)
    except Exception:
        # A description of another FMI version may not even parse as FMI 2.0 does:
        # the version it declares is the reason then.
        _require_fmi2(_declared_version(fmu_path))
        raise
    _require_fmi2(md.fmiVersion)
    variables: dict[str, Variable] = {}
    value_references: dict[str, int] = {}
    for v in md.modelVariables:
        start = None
        if v.start is not None and v.type in ("Real", "Integer", "Boolean"):
            try:
                start = float(v.start in ("true", True) if v.type == "Boolean" else v.start)
            except (TypeError, ValueError):
                start = None
        declared = getattr(v, "declaredType", None)
        low = _bound(v.min if v.min is not None else getattr(declared, "min", None))
        high = _bound(v.max if v.max is not None else getattr(declared, "max", None))
        unit = v.unit if v.unit is not None else getattr(declared, "unit", None)
        variables[v.name] = Variable(
            v.name,
            v.causality,
            v.type,
            start,
            low,
            high,
            unit=None if unit is None else str(unit),
            variability=v.variability,
        )
        value_references[v.name] = v.valueReference
    return md, variables, value_references
