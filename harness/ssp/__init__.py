"""SSP 1.0 scenarios: the data model, the one reader, the loader, the writer and the archives.

A scenario is data (:mod:`.model`); the sources are SSD/SSV files (:mod:`.writer`),
packed with the FMUs into an ``.ssp`` archive (:mod:`.archive`); :mod:`.reader` reads
an archive or a source folder and :mod:`.loader` checks it against the components'
models (:mod:`.models`: an FMU that runs here, or a registry model) into a
:class:`LoadedScenario` ready for the master. :mod:`.osp` names the XML
namespaces and annotations.
"""

from capsule_cosim.harness.ssp.archive import pack, safe_extract
from capsule_cosim.harness.ssp.loader import LoadedScenario, load_scenario
from capsule_cosim.harness.ssp.model import (
    ComponentSpec,
    ConnectionSpec,
    ConnectorSpec,
    Scenario,
)
from capsule_cosim.harness.ssp.osp import NS, OSP_TYPE, SSD_NAME
from capsule_cosim.harness.ssp.reader import SsdDocument, read_ssp
from capsule_cosim.harness.ssp.writer import source_files, write_sources

__all__ = [
    "NS",
    "OSP_TYPE",
    "SSD_NAME",
    "ComponentSpec",
    "ConnectionSpec",
    "ConnectorSpec",
    "LoadedScenario",
    "Scenario",
    "SsdDocument",
    "load_scenario",
    "pack",
    "read_ssp",
    "safe_extract",
    "source_files",
    "write_sources",
]
