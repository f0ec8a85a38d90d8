"""XML names of the scenario files: SSP 1.0 namespaces and the annotations read and written.

Two annotations carry what SSP 1.0 has no element for:

* ``com.opensimulationplatform`` (namespace :data:`OSP_NS`), which libcosim reads: each
  component's communication step as
  ``ssd:Component/ssd:Annotations/ssc:Annotation/osp:StepSizeHint/@value`` (s), and
  the base step as ``ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/
  osp:Algorithm/osp:FixedStepAlgorithm/@baseStepSize`` (s);
* ``org.capsule-cosim.master`` (namespace :data:`CC_NS`) on the system: the recording
  list and period and the timed events, which other importers ignore.

libcosim matches the prefixes ``ssd:``, ``ssc:`` and ``ssv:`` literally, so the files
are written with exactly these prefixes (:data:`NS`).
"""

from __future__ import annotations

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
CC_NS = "urn:capsule-cosim:master"
OSP_TYPE = "com.opensimulationplatform"
"""``ssc:Annotation/@type`` of the OSP annotations."""
CC_TYPE = "org.capsule-cosim.master"
"""``ssc:Annotation/@type`` of this master's annotation."""
NS = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS, "cc": CC_NS}
"""Prefix -> namespace, for writing and for ``find`` paths."""
SSD_NAME = "SystemStructure.ssd"
"""Archive member (and source file) of the system structure description."""
FMU_TYPE = "application/x-fmu-sharedlibrary"
"""``ssd:Component/@type`` of an FMU component."""
STEP_SIZE_HINT = ("osp:StepSizeHint", "value")
"""(path inside the OSP annotation of a component, attribute): its step, s."""
BASE_STEP = ("osp:Algorithm/osp:FixedStepAlgorithm", "baseStepSize")
"""(path inside the OSP annotation of ``ssd:DefaultExperiment``, attribute): base step, s."""
VALUE_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")
"""The SSC type elements of a connector and the SSV value elements of a parameter."""


def qname(prefix: str, tag: str) -> str:
    """The Clark name ``{namespace}tag`` of ``prefix:tag``."""
    return f"{{{NS[prefix]}}}{tag}"
