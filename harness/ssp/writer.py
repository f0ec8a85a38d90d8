"""Write a scenario's SSP 1.0 sources: ``SystemStructure.ssd`` and one ``.ssv`` per component.

Layout (sources under ``ssp_scenarios/<name>/``)::

    SystemStructure.ssd          system, connectors, connections, DefaultExperiment
    resources/<component>.ssv    one parameter set per component (names = FMU variables)

Per-component communication steps are the OSP ``StepSizeHint`` annotation and the
base step the OSP ``FixedStepAlgorithm`` annotation, so libcosim reads the same
rates; timed events and the recording list are this master's annotation on the
system (:mod:`capsule_cosim.harness.ssp.osp`). The XML is built with lxml with the
prefixes ``ssd:``, ``ssc:``, ``ssv:`` exactly.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import quote

from lxml import etree

from capsule_cosim.harness.master import Variable, format_seconds
from capsule_cosim.harness.ssp.model import ComponentSpec, Scenario
from capsule_cosim.harness.ssp.models import registry_variables
from capsule_cosim.harness.ssp.osp import (
    CC_NS,
    CC_TYPE,
    FMU_TYPE,
    OSP_NS,
    OSP_TYPE,
    SSC_NS,
    SSD_NAME,
    SSD_NS,
    SSV_NS,
    qname,
)


def _value_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def ssd_tree(s: Scenario) -> etree._ElementTree:
    """The ``SystemStructure.ssd`` of a scenario."""
    root = etree.Element(
        qname("ssd", "SystemStructureDescription"),
        nsmap={"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS},
        version="1.0",
        name=s.name,
    )
    if s.description:
        root.set("description", s.description)
    system = etree.SubElement(root, qname("ssd", "System"), name=s.name)
    if s.description:
        system.set("description", s.description)
    elements = etree.SubElement(system, qname("ssd", "Elements"))
    for c in s.components:
        comp = etree.SubElement(
            elements,
            qname("ssd", "Component"),
            name=c.name,
            type=FMU_TYPE,
            source=quote(c.source),  # a URI (the reader decodes it)
        )
        if c.description:
            comp.set("description", c.description)
        # SSP 1.0: a Connectors or Connections element holds at least one child.
        if c.connectors:
            conns = etree.SubElement(comp, qname("ssd", "Connectors"))
            for k in c.connectors:
                el = etree.SubElement(conns, qname("ssd", "Connector"), name=k.name, kind=k.kind)
                etree.SubElement(el, qname("ssc", k.type))
        if c.parameters:
            pbs = etree.SubElement(comp, qname("ssd", "ParameterBindings"))
            etree.SubElement(pbs, qname("ssd", "ParameterBinding"), source=c.ssv_member)
        ann = etree.SubElement(comp, qname("ssd", "Annotations"))
        a = etree.SubElement(ann, qname("ssc", "Annotation"), type=OSP_TYPE)
        etree.SubElement(a, qname("osp", "StepSizeHint"), value=format_seconds(c.step))
    if s.connections:
        connections = etree.SubElement(system, qname("ssd", "Connections"))
        for link in s.connections:
            etree.SubElement(
                connections,
                qname("ssd", "Connection"),
                startElement=link.start_element,
                startConnector=link.start_connector,
                endElement=link.end_element,
                endConnector=link.end_connector,
            )
    if s.events or s.recorded:
        ann = etree.SubElement(system, qname("ssd", "Annotations"))
        a = etree.SubElement(ann, qname("ssc", "Annotation"), type=CC_TYPE)
        master = etree.SubElement(
            a,
            qname("cc", "Master"),
            nsmap={"cc": CC_NS},
            recordStep=format_seconds(s.record_step),
        )
        for v in s.recorded:
            etree.SubElement(master, qname("cc", "Record"), variable=v)
        for e in s.events:
            ev = etree.SubElement(
                master,
                qname("cc", "Event"),
                time=format_seconds(e.time),
                action=e.action,
                variable=e.variable,
            )
            if e.value is not None:
                ev.set("value", repr(float(e.value)))
    de = etree.SubElement(
        root,
        qname("ssd", "DefaultExperiment"),
        startTime=format_seconds(s.start_time),
        stopTime=format_seconds(s.stop_time),
    )
    ann = etree.SubElement(de, qname("ssd", "Annotations"))
    a = etree.SubElement(ann, qname("ssc", "Annotation"), type=OSP_TYPE)
    alg = etree.SubElement(a, qname("osp", "Algorithm"))
    etree.SubElement(
        alg, qname("osp", "FixedStepAlgorithm"), baseStepSize=format_seconds(s.base_step)
    )
    return etree.ElementTree(root)


def ssv_tree(
    c: ComponentSpec, variables: Mapping[str, Variable] | None = None
) -> etree._ElementTree:
    """The ``.ssv`` parameter set of one component (types from ``variables`` if given)."""
    root = etree.Element(
        qname("ssv", "ParameterSet"),
        nsmap={"ssv": SSV_NS, "ssc": SSC_NS},
        version="1.0",
        name=c.name,
    )
    params = etree.SubElement(root, qname("ssv", "Parameters"))
    for name, value in c.parameters:
        p = etree.SubElement(params, qname("ssv", "Parameter"), name=name)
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
        etree.SubElement(p, qname("ssv", kind), value=text)
    return etree.ElementTree(root)


def _bytes(tree: etree._ElementTree) -> bytes:
    return bytes(etree.tostring(tree, xml_declaration=True, encoding="UTF-8", pretty_print=True))


def source_files(s: Scenario) -> dict[str, bytes]:
    """Every source file of a scenario: archive member -> content."""
    files = {SSD_NAME: _bytes(ssd_tree(s))}
    for c in s.components:
        if c.parameters:
            files[c.ssv_member] = _bytes(ssv_tree(c, registry_variables(c.model)))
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
