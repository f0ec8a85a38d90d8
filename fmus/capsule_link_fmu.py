"""FMU adapter script of the TCP/IP link to LabVIEW (registry name ``LabviewLink``).

Names the component; everything else is in :mod:`fmus.capsule_fmu_adapter`, except
what a live TCP connection changes: the FMU state cannot be saved (the peer's state
is not in this process) and ``fmi2Terminate`` says bye to the peer and closes the
connection. The file name is unique among the project's FMUs (all FMUs share one
``sys.modules``); in a built FMU it also carries the build hash
(``capsule_link_fmu_<hash>.py``).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

from pythonfmu.enums import Fmi2Status


def _adapter() -> ModuleType:
    """The adapter module: from the source tree, or the copy inside this FMU."""
    if __package__:
        return importlib.import_module(".capsule_fmu_adapter", __package__)
    here = Path(__file__).resolve().parent
    return importlib.import_module(next(here.glob("capsule_fmu_adapter_*.py")).stem)


if TYPE_CHECKING:
    from capsule_cosim.fmus.capsule_fmu_adapter import BlockSlave, escape_log
else:
    BlockSlave = _adapter().BlockSlave
    escape_log = _adapter().escape_log


class LabviewLink(BlockSlave):
    """FMI 2.0 co-simulation slave of ``components.registry.COMPONENTS["LabviewLink"]``."""

    component = "LabviewLink"
    preview_initial_outputs = False  # building the Block opens the connection

    @classmethod
    def supports_state(cls, registry: ModuleType) -> bool:
        """False: the state of the connection and of the peer cannot be saved here."""
        return False

    def terminate(self) -> None:
        """Say bye to the peer and close the connection (errors are logged)."""
        try:
            if self.block is not None:
                self.block.close()
        except Exception as exc:
            self.log(escape_log(f"{self.component} terminate: {exc}"), Fmi2Status.warning)
