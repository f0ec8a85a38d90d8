"""SSP 1.0 scenario files: write the sources, pack archives, load and check them.

Layout (sources under ``ssp_scenarios/<name>/``, archive ``ssp_scenarios/<name>.ssp``)::

    SystemStructure.ssd          system, connectors, connections, DefaultExperiment
    resources/<component>.ssv    one parameter set per component (names = FMU variables)
    resources/<Model>.fmu        the FMUs (archive only; packed from fmus/)

Per-component communication steps are the OSP ``StepSizeHint`` annotation and the
base step the OSP ``FixedStepAlgorithm`` annotation, so libcosim reads the same
rates; timed events and the recording list are a ``org.capsule-cosim.master``
annotation on the system that other importers ignore. All XML is built with lxml
with the prefixes ``ssd:``, ``ssc:``, ``ssv:`` exactly.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path, PurePosixPath
from typing import Any

import fmpy
from capsule_cosim.harness.master.errors import UserError
from capsule_cosim.harness.master.manipulators import TimedEvent
from capsule_cosim.harness.master.slaves import Variable, block_variables
from capsule_cosim.harness.master.timebase import TimeError, format_seconds, to_fraction
from capsule_cosim.harness.ssp.model import ComponentSpec, ConnectionSpec, ConnectorSpec, Scenario
from lxml import etree

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
CC_NS = "urn:capsule-cosim:master"
OSP_TYPE = "com.opensimulationplatform"
CC_TYPE = "org.capsule-cosim.master"
NS = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS, "cc": CC_NS}
SSD_NAME = "SystemStructure.ssd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
SCHEMA_DIR = Path(str(fmpy.__file__)).parent / "ssp" / "schema"


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _value_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


# --------------------------------------------------------------------------- writing
def ssd_tree(s: Scenario) -> etree._ElementTree:
    """The ``SystemStructure.ssd`` of a scenario."""
    root = etree.Element(
        _q("ssd", "SystemStructureDescription"),
        nsmap={"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS},
        version="1.0",
        name=s.name,
    )
    if s.description:
        root.set("description", s.description)
    system = etree.SubElement(root, _q("ssd", "System"), name=s.name)
    if s.description:
        system.set("description", s.description)
    elements = etree.SubElement(system, _q("ssd", "Elements"))
    for c in s.components:
        comp = etree.SubElement(
            elements, _q("ssd", "Component"), name=c.name, type=FMU_TYPE, source=c.source
        )
        if c.description:
            comp.set("description", c.description)
        conns = etree.SubElement(comp, _q("ssd", "Connectors"))
        for k in c.connectors:
            el = etree.SubElement(conns, _q("ssd", "Connector"), name=k.name, kind=k.kind)
            etree.SubElement(el, _q("ssc", k.type))
        if c.parameters:
            pbs = etree.SubElement(comp, _q("ssd", "ParameterBindings"))
            etree.SubElement(pbs, _q("ssd", "ParameterBinding"), source=c.ssv_member)
        ann = etree.SubElement(comp, _q("ssd", "Annotations"))
        a = etree.SubElement(ann, _q("ssc", "Annotation"), type=OSP_TYPE)
        etree.SubElement(a, _q("osp", "StepSizeHint"), value=format_seconds(c.step))
    connections = etree.SubElement(system, _q("ssd", "Connections"))
    for link in s.connections:
        etree.SubElement(
            connections,
            _q("ssd", "Connection"),
            startElement=link.start_element,
            startConnector=link.start_connector,
            endElement=link.end_element,
            endConnector=link.end_connector,
        )
    if s.events or s.recorded:
        ann = etree.SubElement(system, _q("ssd", "Annotations"))
        a = etree.SubElement(ann, _q("ssc", "Annotation"), type=CC_TYPE)
        master = etree.SubElement(
            a,
            f"{{{CC_NS}}}Master",
            nsmap={"cc": CC_NS},
            recordStep=format_seconds(s.record_step),
        )
        for v in s.recorded:
            etree.SubElement(master, f"{{{CC_NS}}}Record", variable=v)
        for e in s.events:
            ev = etree.SubElement(
                master,
                f"{{{CC_NS}}}Event",
                time=format_seconds(e.time),
                action=e.action,
                variable=e.variable,
            )
            if e.value is not None:
                ev.set("value", repr(float(e.value)))
    de = etree.SubElement(
        root,
        _q("ssd", "DefaultExperiment"),
        startTime=format_seconds(s.start_time),
        stopTime=format_seconds(s.stop_time),
    )
    ann = etree.SubElement(de, _q("ssd", "Annotations"))
    a = etree.SubElement(ann, _q("ssc", "Annotation"), type=OSP_TYPE)
    alg = etree.SubElement(a, _q("osp", "Algorithm"))
    etree.SubElement(alg, _q("osp", "FixedStepAlgorithm"), baseStepSize=format_seconds(s.base_step))
    return etree.ElementTree(root)


def ssv_tree(
    c: ComponentSpec, variables: Mapping[str, Variable] | None = None
) -> etree._ElementTree:
    """The ``.ssv`` parameter set of one component (types from ``variables`` if given)."""
    root = etree.Element(
        _q("ssv", "ParameterSet"),
        nsmap={"ssv": SSV_NS, "ssc": SSC_NS},
        version="1.0",
        name=c.name,
    )
    params = etree.SubElement(root, _q("ssv", "Parameters"))
    for name, value in c.parameters:
        p = etree.SubElement(params, _q("ssv", "Parameter"), name=name)
        kind = variables[name].type if variables and name in variables else None
        if kind is None:
            kind = "Integer" if isinstance(value, int) and not isinstance(value, bool) else "Real"
            kind = (
                "Boolean"
                if isinstance(value, bool)
                else "String"
                if isinstance(value, str)
                else kind
            )
        text = _value_text(int(value) if kind == "Integer" else value)  # type: ignore[arg-type]
        etree.SubElement(p, _q("ssv", kind), value=text)
    return etree.ElementTree(root)


def _bytes(tree: etree._ElementTree) -> bytes:
    return bytes(etree.tostring(tree, xml_declaration=True, encoding="UTF-8", pretty_print=True))


def source_files(s: Scenario) -> dict[str, bytes]:
    """Every source file of a scenario: archive member -> content."""
    files = {SSD_NAME: _bytes(ssd_tree(s))}
    for c in s.components:
        if c.parameters:
            vars_ = _registry_variables(c.model)
            files[c.ssv_member] = _bytes(ssv_tree(c, vars_))
    return files


def write_sources(s: Scenario, dest: Path) -> list[Path]:
    """Write the sources of a scenario into ``dest`` (replacing its previous files)."""
    dest = Path(dest)
    if dest.exists():
        shutil.rmtree(dest)
    written = []
    for member, data in source_files(s).items():
        path = dest / member
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        written.append(path)
    return written


def pack(source_dir: Path, archive: Path, fmu_dir: Path) -> Path:
    """Zip a scenario's sources with the FMUs its components reference.

    Parameters
    ----------
    source_dir : Path
        ``ssp_scenarios/<name>/``.
    archive : Path
        The ``.ssp`` to write.
    fmu_dir : Path
        Folder holding ``<Model>.fmu``.
    """
    source_dir = Path(source_dir)
    tree = _parse(source_dir / SSD_NAME, source_dir / SSD_NAME)
    fmus: dict[str, Path] = {}
    for comp in tree.getroot().iterfind(".//ssd:Component", NS):
        src = comp.get("source", "")
        fmu = Path(fmu_dir) / PurePosixPath(src).name
        if not fmu.is_file():
            raise UserError(
                f"file {source_dir / SSD_NAME}: component {comp.get('name')}: "
                f"FMU {fmu} not found (run `capsule-cosim build`)"
            )
        fmus[src] = fmu
    tmp = archive.with_suffix(".ssp.tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(source_dir.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(source_dir).as_posix())
        for member, fmu in sorted(fmus.items()):
            zf.write(fmu, member, compress_type=zipfile.ZIP_STORED)
    os.replace(tmp, archive)
    return archive


# --------------------------------------------------------------------------- reading
def _parse(path: Path, label: Path | str) -> etree._ElementTree:
    try:
        return etree.parse(str(path))
    except OSError as exc:
        raise UserError(f"file {label}: cannot read: {exc}") from None
    except etree.XMLSyntaxError as exc:
        raise UserError(f"file {label}: malformed XML: {exc}") from None


_SCHEMAS: dict[str, etree.XMLSchema] = {}


def _validate(tree: etree._ElementTree, schema_file: str, label: Path | str) -> None:
    if schema_file not in _SCHEMAS:
        _SCHEMAS[schema_file] = etree.XMLSchema(file=str(SCHEMA_DIR / schema_file))
    schema = _SCHEMAS[schema_file]
    if not schema.validate(tree):
        err = schema.error_log[0]
        raise UserError(
            f"file {label}: invalid against the SSP 1.0 schema: line {err.line}: {err.message}"
        )


def safe_extract(archive: Path, dest: Path) -> None:
    """Extract a zip, refusing absolute member paths and members that leave ``dest``."""
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UserError(f"file {archive}: not a readable SSP (zip) archive: {exc}") from None
    root = dest.resolve()
    with zf:
        for info in zf.infolist():
            name = info.filename
            if (
                name.startswith(("/", "\\"))
                or PurePosixPath(name).is_absolute()
                or (len(name) > 1 and name[1] == ":")
            ):
                raise UserError(f"file {archive}: member {name!r} has an absolute path")
            target = (root / name).resolve()
            if target != root and root not in target.parents:
                raise UserError(
                    f"file {archive}: member {name!r} would be extracted outside the "
                    "extraction folder (zip-slip)"
                )
        zf.extractall(root)


def _registry_variables(model: str) -> dict[str, Variable] | None:
    from capsule_cosim.components.registry import COMPONENTS

    return block_variables(COMPONENTS[model]) if model in COMPONENTS else None


def _fmu_variables(fmu: Path) -> dict[str, Variable]:
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    out = {}
    for v in md.modelVariables:
        start = None
        if v.start is not None and v.type in ("Real", "Integer"):
            try:
                start = float(v.start)
            except (TypeError, ValueError):
                start = None
        out[v.name] = Variable(v.name, v.causality, v.type, start)
    return out


@dataclass
class LoadedScenario:
    """A checked scenario and where its files are.

    Attributes
    ----------
    scenario : Scenario
        The data.
    root : Path
        Folder holding ``SystemStructure.ssd`` (an extraction folder for an archive).
    label : str
        The path the user gave (used in messages).
    variables : dict
        ``component -> {variable -> Variable}`` of each component's model.
    fmus : dict
        ``component -> FMU path`` (empty entries when absent, in-process only).
    """

    scenario: Scenario
    root: Path
    label: str
    variables: dict[str, dict[str, Variable]]
    fmus: dict[str, Path] = field(default_factory=dict)
    _tmp: tempfile.TemporaryDirectory[str] | None = None

    def cleanup(self) -> None:
        """Remove the extraction folder of an archive."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def _osp_hint(el: etree._Element, path: str, attr: str) -> str | None:
    for a in el.iterfind("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == OSP_TYPE:
            hit = a.find(path, NS)
            if hit is not None:
                return hit.get(attr)
    return None


def _fraction(text: str | None, what: str, label: str, positive: bool = True) -> Fraction:
    if text is None:
        raise UserError(f"file {label}: {what}: missing")
    try:
        value = to_fraction(text)
    except TimeError as exc:
        raise UserError(f"file {label}: {what} {text!r} s is not representable: {exc}") from None
    if positive and value <= 0:
        raise UserError(f"file {label}: {what} {text!r} s is not positive")
    return value


def _read_ssv(path: Path, label: str) -> tuple[tuple[str, Any, str], ...]:
    tree = _parse(path, label)
    _validate(tree, "SystemStructureParameterValues.xsd", label)
    out = []
    for p in tree.getroot().iterfind("ssv:Parameters/ssv:Parameter", NS):
        for kind in ("Real", "Integer", "Boolean", "String", "Enumeration"):
            el = p.find(f"ssv:{kind}", NS)
            if el is not None:
                text = el.get("value", "")
                value: Any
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
                    raise UserError(
                        f"file {label}: parameter {p.get('name')}: {text!r} is not a {kind}"
                    ) from None
                out.append((p.get("name", ""), value, kind))
                break
    return tuple(out)


def load_scenario(path: Path | str, backend: str = "fmu") -> LoadedScenario:
    """Read, validate and check a scenario (``.ssp`` archive or source folder).

    Parameters
    ----------
    path : Path or str
        ``<name>.ssp`` or a folder with ``SystemStructure.ssd``.
    backend : {'fmu', 'inprocess'}
        'fmu' needs every FMU (from the archive or the folder); 'inprocess' takes the
        variables of the registry model named by the FMU file's stem.

    Raises
    ------
    UserError
        On any bad input, naming the file, the component and the connector.
    """
    path = Path(path)
    label = str(path)
    tmp: tempfile.TemporaryDirectory[str] | None = None
    if path.is_file():
        tmp = tempfile.TemporaryDirectory(prefix="cosim-ssp-")
        try:
            safe_extract(path, Path(tmp.name))
        except Exception:
            tmp.cleanup()
            raise
        root = Path(tmp.name)
    elif path.is_dir():
        root = path
    else:
        raise UserError(f"file {label}: no such scenario archive or folder")
    try:
        loaded = _load(root, label, backend, is_archive=tmp is not None)
    except Exception:
        if tmp is not None:
            tmp.cleanup()
        raise
    loaded._tmp = tmp
    if tmp is not None:
        _fmpy_check(path, label)
    return loaded


def _fmpy_check(path: Path, label: str) -> None:
    """FMPy's own reading of the archive (it validates the SSD and every .ssv)."""
    from fmpy.ssp.ssd import read_ssd

    try:
        read_ssd(str(path))
    except Exception as exc:
        raise UserError(f"file {label}: fmpy.ssp.read_ssd rejects it: {exc}") from None


def _load(root: Path, label: str, backend: str, is_archive: bool) -> LoadedScenario:
    ssd_path = root / SSD_NAME
    ssd_label = f"{label}/{SSD_NAME}" if is_archive or root.is_dir() else label
    if not ssd_path.is_file():
        raise UserError(f"file {label}: no {SSD_NAME}")
    tree = _parse(ssd_path, ssd_label)
    _validate(tree, "SystemStructureDescription.xsd", ssd_label)
    r = tree.getroot()
    system = r.find("ssd:System", NS)
    assert system is not None  # the schema requires it
    if system.find("ssd:Elements/ssd:System", NS) is not None:
        raise UserError(f"file {ssd_label}: nested systems are not supported")

    de = r.find("ssd:DefaultExperiment", NS)
    start = _fraction(
        de.get("startTime", "0") if de is not None else "0", "startTime", ssd_label, False
    )
    stop = _fraction(de.get("stopTime", "20") if de is not None else "20", "stopTime", ssd_label)
    base_text = None
    if de is not None:
        base_text = _osp_hint(de, "osp:Algorithm/osp:FixedStepAlgorithm", "baseStepSize")
    base = _fraction(base_text or "0.001", "FixedStepAlgorithm baseStepSize", ssd_label)

    components: list[ComponentSpec] = []
    variables: dict[str, dict[str, Variable]] = {}
    fmus: dict[str, Path] = {}
    for el in system.iterfind("ssd:Elements/ssd:Component", NS):
        name = el.get("name", "")
        where = f"file {ssd_label}: component {name}"
        if name in variables:
            raise UserError(f"{where}: duplicate component name")
        source = el.get("source", "")
        member = PurePosixPath(source)
        if member.is_absolute() or ".." in member.parts or "://" in source:
            raise UserError(f"{where}: source {source!r} must be a relative archive member")
        fmu = root / source
        model = member.stem
        vars_: dict[str, Variable] | None
        if fmu.is_file():
            fmus[name] = fmu
        if backend == "fmu":
            if not fmu.is_file():
                raise UserError(
                    f"{where}: FMU {source} is missing"
                    + (" from the archive" if is_archive else "")
                )
            try:
                vars_ = _fmu_variables(fmu)
            except Exception as exc:
                raise UserError(f"{where}: FMU {source} is unreadable: {exc}") from None
        else:
            vars_ = _registry_variables(model)
            if vars_ is None:
                raise UserError(
                    f"{where}: model {model!r} (from {source}) has no in-process implementation; "
                    "use --backend fmu"
                )
        variables[name] = vars_

        connectors = []
        for k in el.iterfind("ssd:Connectors/ssd:Connector", NS):
            kname, kind = k.get("name", ""), k.get("kind", "")
            kw = f"{where}: connector {kname}"
            if kname not in vars_:
                raise UserError(f"{kw}: model {model} has no variable {kname!r}")
            var = vars_[kname]
            if kind not in ("input", "output"):
                raise UserError(f"{kw}: kind {kind!r} is not supported (input or output)")
            if var.causality != kind:
                raise UserError(
                    f"{kw}: causality mismatch: declared {kind} but the model's variable "
                    f"is {var.causality}"
                )
            typ = next(
                (
                    t
                    for t in ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")
                    if k.find(f"ssc:{t}", NS) is not None
                ),
                var.type,
            )
            if typ != var.type:
                raise UserError(
                    f"{kw}: type mismatch: declared {typ} but the model's variable is {var.type}"
                )
            if typ not in ("Real", "Integer"):
                raise UserError(f"{kw}: type {typ} is not supported (Real or Integer)")
            connectors.append(ConnectorSpec(kname, kind, typ))  # type: ignore[arg-type]

        params: list[tuple[str, Any]] = []
        for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            src = b.get("source")
            if src is None:
                raise UserError(
                    f"{where}: inline parameter values are not supported; use a .ssv source"
                )
            ssv_member = PurePosixPath(src)
            if ssv_member.is_absolute() or ".." in ssv_member.parts:
                raise UserError(
                    f"{where}: parameter source {src!r} must be a relative archive member"
                )
            ssv_label = f"{label}/{src}"
            if not (root / src).is_file():
                raise UserError(f"{where}: parameter set {src} is missing")
            for pname, value, kind in _read_ssv(root / src, ssv_label):
                pw = f"file {ssv_label}: component {name}: parameter {pname}"
                if pname not in vars_:
                    raise UserError(f"{pw}: model {model} has no variable {pname!r}")
                var = vars_[pname]
                if var.causality == "output":
                    raise UserError(f"{pw}: an output cannot be given a value")
                if kind != var.type and not (kind == "Integer" and var.type == "Real"):
                    raise UserError(f"{pw}: type mismatch: {kind} value for a {var.type} variable")
                if isinstance(value, float) and not math.isfinite(value):
                    raise UserError(f"{pw}: value {value} is not finite")
                params.append((pname, value))

        hint = _osp_hint(el, "osp:StepSizeHint", "value")
        step = (
            base if hint is None else _fraction(hint, f"component {name}: StepSizeHint", ssd_label)
        )
        if (step / base).denominator != 1:
            raise UserError(
                f"file {ssd_label}: component {name}: StepSizeHint {hint} s is not a multiple of "
                f"the base step {format_seconds(base)} s (unrepresentable rate)"
            )
        components.append(
            ComponentSpec(
                name, source, step, tuple(connectors), tuple(params), el.get("description", "")
            )
        )

    by_name = {c.name: c for c in components}
    connections = []
    driven: dict[tuple[str, str], ConnectionSpec] = {}
    for k in system.iterfind("ssd:Connections/ssd:Connection", NS):
        spec = ConnectionSpec(
            k.get("startElement", ""),
            k.get("startConnector", ""),
            k.get("endElement", ""),
            k.get("endConnector", ""),
        )
        cw = f"file {ssd_label}: connection {spec}"
        ends = []
        for elem, conn in (
            (spec.start_element, spec.start_connector),
            (spec.end_element, spec.end_connector),
        ):
            if not elem:
                raise UserError(
                    f"{cw}: connections to the system's own connectors are not supported"
                )
            if elem not in by_name:
                raise UserError(f"{cw}: no component {elem!r}")
            found = by_name[elem].connector(conn)
            if found is None:
                raise UserError(
                    f"{cw}: component {elem} has no connector {conn!r} (unknown connector)"
                )
            ends.append(found)
        a, b = ends
        if a.kind != "output" or b.kind != "input":
            raise UserError(
                f"{cw}: causality mismatch: must run from an output to an input "
                f"(component {spec.start_element} connector {a.name} is {a.kind}, "
                f"component {spec.end_element} connector {b.name} is {b.kind})"
            )
        if a.type != b.type:
            raise UserError(
                f"{cw}: type mismatch: component {spec.start_element} connector {a.name} "
                f"is {a.type}, "
                f"component {spec.end_element} connector {b.name} is {b.type}"
            )
        key = (spec.end_element, spec.end_connector)
        if key in driven:
            raise UserError(
                f"{cw}: component {key[0]} connector {key[1]} is already driven by {driven[key]}"
            )
        driven[key] = spec
        connections.append(spec)

    for c in components:
        bound = {k for k, _ in c.parameters}
        declared = {k.name for k in c.connectors if k.kind == "input"}
        for vname, var in variables[c.name].items():
            if var.causality != "input" or (c.name, vname) in driven or vname in bound:
                continue
            if vname in declared or var.start is None:
                raise UserError(
                    f"file {ssd_label}: component {c.name}: connector {vname}: input is neither "
                    "connected nor given a start value"
                )

    events, recorded, record_step = _master_annotation(system, ssd_label, variables, driven, start)
    scenario = Scenario(
        name=r.get("name", root.name),
        description=r.get("description", ""),
        components=tuple(components),
        connections=tuple(connections),
        base_step=base,
        start_time=start,
        stop_time=stop,
        events=events,
        recorded=recorded,
        record_step=record_step,
    )
    return LoadedScenario(scenario, root, label, variables, fmus)


def _master_annotation(
    system: etree._Element,
    label: str,
    variables: Mapping[str, Mapping[str, Variable]],
    driven: Mapping[tuple[str, str], ConnectionSpec],
    start: Fraction,
) -> tuple[tuple[TimedEvent, ...], tuple[str, ...], Fraction]:
    master = None
    for a in system.iterfind("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == CC_TYPE:
            master = a.find("cc:Master", NS)
    if master is None:
        return (), (), Fraction(1, 1000)
    record_step = _fraction(master.get("recordStep", "0.001"), "recordStep", label)

    def check_var(full: str, what: str) -> tuple[str, str, Variable]:
        comp, _, var = full.partition(".")
        if comp not in variables:
            raise UserError(f"file {label}: {what} {full!r}: no component {comp!r}")
        if var not in variables[comp]:
            raise UserError(
                f"file {label}: {what} {full!r}: component {comp} has no variable {var!r}"
            )
        return comp, var, variables[comp][var]

    recorded = []
    for rec in master.iterfind("cc:Record", NS):
        full = rec.get("variable", "")
        _, _, v = check_var(full, "recorded variable")
        if v.causality != "output":
            raise UserError(f"file {label}: recorded variable {full!r} is not an output")
        recorded.append(full)
    events = []
    for ev in master.iterfind("cc:Event", NS):
        full = ev.get("variable", "")
        comp, var, v = check_var(full, "event variable")
        action = ev.get("action", "set")
        if action not in ("set", "override", "release"):
            raise UserError(f"file {label}: event on {full!r}: unknown action {action!r}")
        t = _fraction(ev.get("time"), f"event on {full!r}: time", label, positive=False)
        if t < start:
            raise UserError(
                f"file {label}: event on {full!r}: time {float(t)} s is before the start"
            )
        text = ev.get("value")
        value = None
        if text is not None:
            try:
                value = float(text)
            except ValueError:
                raise UserError(
                    f"file {label}: event on {full!r}: value {text!r} is not a number"
                ) from None
        if action == "set":
            if value is None:
                raise UserError(f"file {label}: event set {full!r}: needs a value")
            if (comp, var) in driven:
                raise UserError(
                    f"file {label}: event set {full!r}: the input is connected; "
                    "use action 'override'"
                )
            if v.causality == "output":
                raise UserError(
                    f"file {label}: event set {full!r}: cannot set an output; use 'override'"
                )
        elif v.causality not in ("input", "output") or (
            v.causality == "input" and (comp, var) not in driven
        ):
            raise UserError(
                f"file {label}: event {action} {full!r}: only connected inputs and outputs "
                "can be overridden"
            )
        events.append(TimedEvent(t, full, action, value))  # type: ignore[arg-type]
    return tuple(events), tuple(recorded), record_step
