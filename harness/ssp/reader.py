"""The one reader of SSP 1.0 scenario files: an ``.ssp`` archive or a source folder.

What the files say, read once, before any check against the components' models
(:mod:`capsule_cosim.harness.ssp.loader` does those). FMPy's
:func:`fmpy.ssp.ssd.read_ssd` reads the system: the components and their sources, the
connectors' names and kinds, the ``.ssv`` parameter sets bound to each component, the
connections and the system's name. lxml reads what FMPy leaves out: the
``DefaultExperiment`` start and stop times, the OSP annotations (each component's
``StepSizeHint`` and the ``FixedStepAlgorithm`` base step, as libcosim reads them), the
connectors' SSC types, the descriptions and this master's annotation (recording and
timed events). lxml also checks each file first, so that a malformed or invalid file
is reported with its path and line.

FMPy reads archives only; a source folder is handed to it as an in-memory archive of
its ``SystemStructure.ssd`` and bound ``.ssv`` files.

Refused here, each with the file and the element named: a component that is not an
FMU (``type`` other than ``application/x-fmu-sharedlibrary``, e.g. a nested
``application/x-ssp-definition``) or not run as co-simulation (``implementation``
``ModelExchange``), parameter bindings and signal dictionaries (or references to
them) on the system, a binding of another ``type``
than a ``.ssv``, with ``sourceBase="component"``, with inline values beside its
source or a source that is not the member's plain name (a scheme, ``./``,
percent-encoding), a connector declared twice in one component, a
parameter given twice in one ``.ssv``, an OSP ``StepSizeHint`` or
``FixedStepAlgorithm`` without its value, and an SSD or SSV file larger than
:data:`MAX_XML_BYTES`. A component's ``source`` is a URI: it is percent-decoded into
the archive member's name.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO
from urllib.parse import unquote, urlsplit

from fmpy.ssp import ssd as fmpy_ssd
from lxml import etree

from capsule_cosim.harness.master import ParamValue, UserError
from capsule_cosim.harness.ssp.model import ConnectionSpec, not_of_type
from capsule_cosim.harness.ssp.osp import (
    BASE_STEP,
    CC_TYPE,
    NS,
    OSP_TYPE,
    SSD_NAME,
    STEP_SIZE_HINT,
    VALUE_TYPES,
)

SCHEMA_DIR = Path(str(fmpy_ssd.__file__)).parent / "schema"
"""FMPy's copy of the SSP 1.0 XML schemas."""
SSD_SCHEMA = "SystemStructureDescription.xsd"
SSV_SCHEMA = "SystemStructureParameterValues.xsd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
"""The component type this master runs (the SSP default)."""
SSV_MIME = "application/x-ssp-parameter-set"
"""The parameter binding type this reader reads (the SSP default): a ``.ssv`` file."""
IMPLEMENTATIONS = ("any", "CoSimulation")
"""``ssd:Component/@implementation`` values this master runs (as co-simulation)."""
MAX_XML_BYTES = 64 * 2**20
"""Largest SSD or SSV file read, bytes."""


@dataclass(frozen=True)
class SsdConnector:
    """A connector as declared.

    Attributes
    ----------
    name, kind : str
        Its ``name`` and ``kind`` attributes.
    type : str or None
        Its SSC type element ('Real', 'Integer', ...; None if none).
    unit : str or None
        That element's ``unit`` attribute (None if absent).
    """

    name: str
    kind: str
    type: str | None
    unit: str | None = None


@dataclass(frozen=True)
class SsvParameter:
    """One parameter of a ``.ssv`` file.

    Attributes
    ----------
    name : str
        Variable name.
    type : str
        Its value element: 'Real', 'Integer', 'Boolean', 'String', 'Enumeration' or 'Binary'.
    text : str
        The ``value`` attribute as written.
    value : float, int, bool or str
        The value (float for Real, int for Integer, bool for Boolean, else the text).
    unit : str or None
        The unit the value is given in (a Real's ``unit`` attribute; None if absent).
    """

    name: str
    type: str
    text: str
    value: ParamValue
    unit: str | None = None


@dataclass(frozen=True)
class SsvFile:
    """A parameter set bound to a component: its archive member and parameters."""

    source: str
    label: str
    """The file's path in messages."""
    parameters: tuple[SsvParameter, ...]


@dataclass(frozen=True)
class SsdComponent:
    """One ``ssd:Component`` as written.

    Attributes
    ----------
    name, source, description : str
        Instance name, FMU archive member (the ``source`` URI percent-decoded) and
        description.
    connectors : tuple of SsdConnector
        Declared connectors, in order.
    parameter_sets : tuple of SsvFile
        The ``.ssv`` files of its parameter bindings.
    step_size_hint : str or None
        OSP ``StepSizeHint`` value, s, as written (None: the base step).
    """

    name: str
    source: str
    description: str
    connectors: tuple[SsdConnector, ...]
    parameter_sets: tuple[SsvFile, ...]
    step_size_hint: str | None


@dataclass(frozen=True)
class MasterEvent:
    """A ``cc:Event`` as written: time (s), action, ``component.variable`` and value."""

    time: str | None
    action: str
    variable: str
    value: str | None


@dataclass(frozen=True)
class MasterAnnotation:
    """This master's annotation on the system: record period (s), recorded outputs, events."""

    record_step: str
    records: tuple[str, ...]
    events: tuple[MasterEvent, ...]


@dataclass(frozen=True)
class SsdDocument:
    """Everything the scenario files say, unchecked against the models.

    Attributes
    ----------
    label : str
        The SSD's path in messages (``<archive or folder>/SystemStructure.ssd``).
    name, description : str
        The system structure description's name and description.
    components : tuple of SsdComponent
        In document order.
    connections : tuple of ConnectionSpec
        In document order (an empty element name: the system's own connector).
    start_time, stop_time : str or None
        ``DefaultExperiment`` attributes, s, as written (None if absent).
    base_step : str or None
        OSP ``FixedStepAlgorithm/@baseStepSize``, s, as written (None if absent).
    master : MasterAnnotation or None
        This master's annotation, if present.
    """

    label: str
    name: str
    description: str
    components: tuple[SsdComponent, ...]
    connections: tuple[ConnectionSpec, ...]
    start_time: str | None
    stop_time: str | None
    base_step: str | None
    master: MasterAnnotation | None


class _Members:
    """The files of an ``.ssp`` archive or of a source folder, by archive member name."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.label = str(path)
        self.is_archive = path.is_file()
        self._names: set[str] | None = None
        if self.is_archive:
            try:
                with zipfile.ZipFile(path) as zf:
                    self._names = set(zf.namelist())
            except (zipfile.BadZipFile, OSError) as exc:
                raise UserError(
                    f"file {self.label}: not a readable SSP (zip) archive: {exc}"
                ) from None
        elif not path.is_dir():
            raise UserError(f"file {self.label}: no such scenario archive or folder")
        self.read_members: dict[str, bytes] = {}

    def has(self, member: str) -> bool:
        if self._names is not None:
            return member in self._names
        return (self.path / member).is_file()

    def read(self, member: str) -> bytes:
        label = f"{self.label}/{member}"
        try:
            if self.is_archive:
                with zipfile.ZipFile(self.path) as zf:
                    size = zf.getinfo(member).file_size
                    if size > MAX_XML_BYTES:
                        raise UserError(_too_large(label, size))
                    data = zf.read(member)
            else:
                size = (self.path / member).stat().st_size
                if size > MAX_XML_BYTES:
                    raise UserError(_too_large(label, size))
                data = (self.path / member).read_bytes()
        except (OSError, KeyError, zipfile.BadZipFile) as exc:
            raise UserError(f"file {label}: cannot read: {exc}") from None
        self.read_members[member] = data
        return data

    def for_fmpy(self) -> str | IO[bytes]:
        """The archive's path, or an in-memory archive of the folder's files read so far."""
        if self.is_archive:
            return str(self.path)
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            for member, data in self.read_members.items():
                zf.writestr(member, data)
        buf.seek(0)
        return buf


def _too_large(label: str, size: int) -> str:
    return f"file {label}: {size} bytes is larger than the {MAX_XML_BYTES} bytes accepted"


def _parse(members: _Members, member: str, label: str) -> etree._Element:
    try:
        return etree.fromstring(members.read(member), base_url=PurePosixPath(member).name)
    except etree.XMLSyntaxError as exc:
        raise UserError(f"file {label}: malformed XML: {exc}") from None


_SCHEMAS: dict[str, etree.XMLSchema] = {}


def _validate(root: etree._Element, schema_file: str, label: str) -> None:
    if schema_file not in _SCHEMAS:
        _SCHEMAS[schema_file] = etree.XMLSchema(file=str(SCHEMA_DIR / schema_file))
    schema = _SCHEMAS[schema_file]
    if not schema.validate(root):
        err = schema.error_log[0]
        raise UserError(
            f"file {label}: invalid against the SSP 1.0 schema: line {err.line}: {err.message}"
        )


def _annotation_value(el: etree._Element | None, where: tuple[str, str], label: str) -> str | None:
    """``where = (path, attribute)`` inside the OSP annotation of ``el`` (None if absent).

    Raises
    ------
    UserError
        The element is there without the attribute: the step it stands for is unknown,
        and taking the default instead would run at a rate nobody asked for.
    """
    if el is None:
        return None
    path, attr = where
    for a in el.iterfind("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == OSP_TYPE:
            hit = a.find(path, NS)
            if hit is not None:
                value = hit.get(attr)
                if value is None:
                    raise UserError(f"{label}: {path.split(':')[-1]} has no {attr}")
                return value
    return None


def _no_transformations(system: etree._Element, label: str) -> None:
    """Refuse a connection that transforms its value (SSP's linear or mapping
    transformations): the master copies each value unchanged, so the transformation
    would be silently lost."""
    for el in system.iterfind("ssd:Connections/ssd:Connection", NS):
        for child in el:
            name = etree.QName(child).localname
            if name.endswith("Transformation"):
                start = f"{el.get('startElement')}.{el.get('startConnector')}"
                end = f"{el.get('endElement')}.{el.get('endConnector')}"
                raise UserError(
                    f"file {label}: connection {start} -> {end}: a {name} is not supported "
                    "(values are passed unchanged)"
                )


def _master_annotation(system: etree._Element) -> MasterAnnotation | None:
    master = None
    for a in system.iterfind("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == CC_TYPE:
            master = a.find("cc:Master", NS)
    if master is None:
        return None
    return MasterAnnotation(
        record_step=master.get("recordStep", "0.001"),
        records=tuple(r.get("variable", "") for r in master.iterfind("cc:Record", NS)),
        events=tuple(
            MasterEvent(
                e.get("time"), e.get("action", "set"), e.get("variable", ""), e.get("value")
            )
            for e in master.iterfind("cc:Event", NS)
        ),
    )


def _connector(name: str, kind: str, el: etree._Element) -> SsdConnector:
    """The connector ``el`` with its type element and unit."""
    for t in VALUE_TYPES:
        typed = el.find(f"ssc:{t}", NS)
        if typed is not None:
            return SsdConnector(name, kind, t, typed.get("unit"))
    return SsdConnector(name, kind, None)


def _no_repeated_connectors(connectors: tuple[SsdConnector, ...], where: str) -> None:
    """Refuse a connector name declared twice: the master binds each name once."""
    seen: set[str] = set()
    for c in connectors:
        if c.name in seen:
            raise UserError(f"{where}: connector {c.name} is declared twice")
        seen.add(c.name)


def _check_bindings(el: etree._Element, where: str, members: _Members) -> list[str]:
    """The ``.ssv`` members bound to a component, each read and validated."""
    sources = []
    for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        src = b.get("source")
        if src is None:
            raise UserError(
                f"{where}: inline parameter values are not supported; use a .ssv source"
            )
        member = PurePosixPath(src)
        if member.is_absolute() or ".." in member.parts:
            raise UserError(f"{where}: parameter source {src!r} must be a relative archive member")
        # FMPy, which reads the values, looks the source up as the member's name itself.
        if str(member) != src or "%" in src or urlsplit(src).scheme:
            raise UserError(
                f"{where}: parameter source {src!r} is not supported: write the archive "
                f"member's own name (e.g. resources/{unquote(member.name)}), "
                "without a scheme, './' or percent-encoding"
            )
        # What SSP 1.0 allows on a binding and this reader does not apply: refused.
        # (A prefix or a mapping changes which variable a value reaches.)
        unsupported = (
            (
                b.get("type", SSV_MIME) != SSV_MIME,
                f"type {b.get('type')} is not supported (only {SSV_MIME}, a .ssv file)",
            ),
            (
                b.get("sourceBase", "SSD") != "SSD",
                f"sourceBase {b.get('sourceBase')!r} is not supported (sources are archive "
                "members, resolved against the SSD)",
            ),
            (
                b.find("ssd:ParameterValues", NS) is not None,
                "inline ParameterValues beside a source (SSP 1.0 allows one or the other; "
                "inline values are not supported)",
            ),
            (
                bool(b.get("prefix")),
                f"prefix {b.get('prefix')!r} is not supported; name the variables in the "
                ".ssv as the FMU does",
            ),
            (
                b.find("ssd:ParameterMapping", NS) is not None,
                "a ParameterMapping is not supported; give the values in the .ssv under the "
                "variables' own names",
            ),
        )
        for refused, reason in unsupported:
            if refused:
                raise UserError(f"{where}: parameter binding {src}: {reason}")
        if not members.has(src):
            raise UserError(f"{where}: parameter set {src} is missing")
        label = f"{members.label}/{src}"
        _validate(_parse(members, src, label), SSV_SCHEMA, label)
        sources.append(src)
    return sources


def _value(p: fmpy_ssd.Parameter, label: str) -> SsvParameter:
    kind = str(p.type)
    text = "" if p.value is None else str(p.value)
    value: ParamValue
    try:
        if kind == "Real":
            value = float(text)
        elif kind == "Integer":
            value = int(text)
        elif kind == "Boolean":
            value = text.strip().lower() in ("true", "1")
        else:
            value = text
    except ValueError:
        raise UserError(f"file {label}: parameter {p.name}: {text!r} {not_of_type(kind)}") from None
    unit = getattr(p, "unit", None)
    return SsvParameter(str(p.name), kind, text, value, None if unit is None else str(unit))


def _no_repeats(values: tuple[SsvParameter, ...], where: str) -> None:
    first: dict[str, SsvParameter] = {}
    for p in values:
        if p.name in first:
            raise UserError(
                f"{where}: parameter {p.name} is given twice "
                f"(values {first[p.name].text!r} and {p.text!r})"
            )
        first[p.name] = p


def read_ssp(path: Path | str) -> SsdDocument:
    """Read a scenario's SSD and bound ``.ssv`` files from an archive or a source folder.

    Parameters
    ----------
    path : Path or str
        ``<name>.ssp`` or a folder holding ``SystemStructure.ssd``.

    Returns
    -------
    SsdDocument
        What the files say.

    Raises
    ------
    UserError
        A file is missing, unreadable, malformed or invalid against the SSP 1.0 schema,
        the system nests systems, or a parameter binding is inline, leaves the archive
        or names a missing ``.ssv``; the message names the file (and the component).
    """
    members = _Members(Path(path))
    label = members.label
    ssd_label = f"{label}/{SSD_NAME}"
    if not members.has(SSD_NAME):
        raise UserError(f"file {label}: no {SSD_NAME}")
    root = _parse(members, SSD_NAME, ssd_label)
    _validate(root, SSD_SCHEMA, ssd_label)
    system = root.find("ssd:System", NS)
    assert system is not None  # the schema requires it
    if system.find("ssd:Elements/ssd:System", NS) is not None:
        raise UserError(f"file {ssd_label}: nested systems are not supported")
    # SSP applies them to the components by hierarchical name; this reader does not.
    if system.find("ssd:ParameterBindings", NS) is not None:
        raise UserError(
            f"file {ssd_label}: system {system.get('name', '')}: ParameterBindings on the "
            "system are not supported; bind each component's .ssv in its ssd:Component"
        )
    for what in ("ssd:SignalDictionaries", "ssd:Elements/ssd:SignalDictionaryReference"):
        if system.find(what, NS) is not None:
            raise UserError(
                f"file {ssd_label}: system {system.get('name', '')}: "
                f"{what.split(':')[-1]} is not supported (connect components directly)"
            )
    elements = system.findall("ssd:Elements/ssd:Component", NS)
    for el in elements:
        kind = el.get("type", FMU_TYPE)
        if kind != FMU_TYPE:
            raise UserError(
                f"file {ssd_label}: component {el.get('name', '')}: type {kind} is not "
                f"supported (only FMUs, {FMU_TYPE})"
            )
        implementation = el.get("implementation", "any")
        if implementation not in IMPLEMENTATIONS:
            raise UserError(
                f"file {ssd_label}: component {el.get('name', '')}: implementation "
                f"{implementation} is not supported (FMUs run as CoSimulation)"
            )
    bound = [
        _check_bindings(el, f"file {ssd_label}: component {el.get('name', '')}", members)
        for el in elements
    ]
    try:
        ssd = fmpy_ssd.read_ssd(members.for_fmpy(), validate=False)
    except Exception as exc:  # FMPy raises bare Exceptions
        raise UserError(f"file {label}: fmpy.ssp.read_ssd rejects it: {exc}") from None
    read = [e for e in ssd.system.elements if isinstance(e, fmpy_ssd.Component)]
    components = []
    for el, comp, sources in zip(elements, read, bound, strict=True):
        where = f"file {ssd_label}: component {comp.name}"
        connectors = tuple(
            _connector(str(c.name or ""), str(c.kind or ""), k)
            for c, k in zip(
                comp.connectors, el.findall("ssd:Connectors/ssd:Connector", NS), strict=True
            )
        )
        _no_repeated_connectors(connectors, where)
        sets = []
        for binding, src in zip(comp.parameterBindings, sources, strict=True):
            ssv_label = f"{label}/{src}"
            values = tuple(_value(p, ssv_label) for p in binding.parameterValues[0].parameters)
            _no_repeats(values, f"file {ssv_label}: component {comp.name}")
            sets.append(SsvFile(src, ssv_label, values))
        components.append(
            SsdComponent(
                name=str(comp.name or ""),
                source=unquote(str(comp.source or "")),  # a URI: resources/My%20Model.fmu
                description=el.get("description", ""),
                connectors=connectors,
                parameter_sets=tuple(sets),
                step_size_hint=_annotation_value(el, STEP_SIZE_HINT, where),
            )
        )
    connections = tuple(
        ConnectionSpec(
            c.startElement or "", c.startConnector or "", c.endElement or "", c.endConnector or ""
        )
        for c in ssd.system.connections
    )
    _no_transformations(system, ssd_label)
    de = root.find("ssd:DefaultExperiment", NS)
    return SsdDocument(
        label=ssd_label,
        name=str(ssd.name or members.path.stem),
        description=root.get("description", ""),
        components=tuple(components),
        connections=connections,
        start_time=de.get("startTime") if de is not None else None,
        stop_time=de.get("stopTime") if de is not None else None,
        base_step=_annotation_value(de, BASE_STEP, f"file {ssd_label}: DefaultExperiment"),
        master=_master_annotation(system),
    )
