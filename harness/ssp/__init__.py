"""SSP 1.0 scenarios: the data model, the one reader, the writer and the archives.

A scenario is data (:mod:`.model`); the sources are SSD/SSV files, packed with the
FMUs into an ``.ssp`` archive; loading reads and checks an archive or a source folder
into a :class:`LoadedScenario` ready for the master.
"""

from capsule_cosim.harness.ssp.files import (
    NS,
    OSP_TYPE,
    SSD_NAME,
    LoadedScenario,
    load_scenario,
    pack,
    source_files,
    write_sources,
)
from capsule_cosim.harness.ssp.model import (
    ComponentSpec,
    ConnectionSpec,
    ConnectorSpec,
    Scenario,
)

__all__ = [
    "NS",
    "OSP_TYPE",
    "SSD_NAME",
    "ComponentSpec",
    "ConnectionSpec",
    "ConnectorSpec",
    "LoadedScenario",
    "Scenario",
    "load_scenario",
    "pack",
    "source_files",
    "write_sources",
]
