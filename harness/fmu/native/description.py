"""``modelDescription.xml`` of a native FMU: the Python twin's variables, Python-free flags.

Variables, value references, units, display units, start values, accepted ranges
(``min``/``max``), the default experiment and the model structure are those of the
Python FMU of the same component, in the same encoding
(:mod:`fmus.capsule_fmu_description`). The capability flags differ: no execution tool is needed, and ``SourceFiles`` lists the C
files in ``sources/`` so an importer can rebuild the binary for its platform.
"""

from __future__ import annotations

import hashlib
import uuid
from xml.dom import minidom
from xml.etree.ElementTree import Element, SubElement, tostring

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.fmus.capsule_fmu_adapter import AUTHOR, LICENSE, VERSION, BlockSlave
from capsule_cosim.fmus.capsule_fmu_description import (
    model_structure,
    range_attributes,
    unit_definitions,
    value_text,
)
from capsule_cosim.harness.fmu.native.codegen import NativeModel, variables

GENERATION_TOOL = "capsule-cosim native"
NO_GUID = "{00000000-0000-0000-0000-000000000000}"
LOG_CATEGORIES = (
    ("logStatusWarning", "Log messages with fmi2Warning status."),
    ("logStatusDiscard", "Log messages with fmi2Discard status."),
    ("logStatusError", "Log messages with fmi2Error status."),
    ("logStatusFatal", "Log messages with fmi2Fatal status."),
    ("logAll", "Log all messages."),
)


def model_description(model: NativeModel, source_files: list[str], guid: str = NO_GUID) -> str:
    """The model description of ``model`` as an XML document (pretty-printed, UTF-8 text).

    Parameters
    ----------
    model : NativeModel
        Native model.
    source_files : list of str
        The C files (``.c``) of ``sources/``, listed in ``SourceFiles``.
    guid : str
        GUID to write.

    Returns
    -------
    str
        The document.
    """
    ct = COMPONENTS[model.component]
    vs = variables(model)
    root = Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": model.name,
            "guid": guid,
            "description": f"{ct.description} (native C, no Python)",
            "author": AUTHOR,
            "version": VERSION,
            "license": LICENSE,
            "generationTool": GENERATION_TOOL,
            "variableNamingConvention": "structured",
        },
    )
    cosim = SubElement(
        root,
        "CoSimulation",
        {
            "modelIdentifier": model.name,
            "needsExecutionTool": "false",
            "canHandleVariableCommunicationStepSize": "true",
            "canInterpolateInputs": "false",
            "canBeInstantiatedOnlyOncePerProcess": "false",
            "canNotUseMemoryManagementFunctions": "true",
            "canGetAndSetFMUstate": "true",
            "canSerializeFMUstate": "false",
            "providesDirectionalDerivative": "false",
        },
    )
    files = SubElement(cosim, "SourceFiles")
    for name in source_files:
        SubElement(files, "File", name=name)
    root.append(unit_definitions(v.unit for v in vs if v.kind == "Real"))
    cats = SubElement(root, "LogCategories")
    for name, text in LOG_CATEGORIES:
        SubElement(cats, "Category", name=name, description=text)
    exp = BlockSlave.default_experiment
    SubElement(
        root,
        "DefaultExperiment",
        startTime=repr(float(exp.start_time)),
        stopTime=repr(float(exp.stop_time)),
        stepSize=repr(float(exp.step_size)),
    )
    model_vars = SubElement(root, "ModelVariables")
    for vr, v in enumerate(vs):
        attrs = {
            "name": v.name,
            "valueReference": str(vr),
            "description": v.description,
            "causality": v.causality,
            "variability": v.variability,
        }
        if v.initial is not None:
            attrs["initial"] = v.initial
        sv = SubElement(model_vars, "ScalarVariable", attrs)
        typed: dict[str, str] = {}
        if v.causality != "output":
            typed["start"] = value_text(v.kind, v.start)
        if v.kind == "Real":
            typed["unit"] = v.unit
            if v.display_unit:
                typed["displayUnit"] = v.display_unit
        typed.update(range_attributes(v.kind, v.low, v.high))
        SubElement(sv, v.kind, typed)
    model_structure(SubElement(root, "ModelStructure"), [v.causality for v in vs])
    pretty = minidom.parseString(tostring(root, encoding="utf-8")).toprettyxml(indent="  ")
    return pretty.replace('<?xml version="1.0" ?>', '<?xml version="1.0" encoding="UTF-8"?>', 1)


def content_guid(*texts: str) -> str:
    """A GUID derived from the content (same content, same GUID: deterministic builds)."""
    digest = hashlib.sha256("\0".join(texts).encode("utf-8")).hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, digest)) + "}"
