"""FMU adapter script of the four coil current drivers (registry name ``CurrentDriver``).

Only names the component: everything else is in :mod:`fmus.capsule_fmu_adapter`. The
file name is unique among the project's FMUs (all FMUs share one ``sys.modules``); in
a built FMU it also carries the build hash (``capsule_driver_fmu_<hash>.py``).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING


def _adapter() -> ModuleType:
    """The adapter module: from the source tree, or the copy inside this FMU."""
    if __package__:
        return importlib.import_module(".capsule_fmu_adapter", __package__)
    here = Path(__file__).resolve().parent
    return importlib.import_module(next(here.glob("capsule_fmu_adapter_*.py")).stem)


if TYPE_CHECKING:
    from capsule_cosim.fmus.capsule_fmu_adapter import BlockSlave
else:
    BlockSlave = _adapter().BlockSlave


class CurrentDriver(BlockSlave):
    """FMI 2.0 co-simulation slave of ``components.registry.COMPONENTS["CurrentDriver"]``."""

    component = "CurrentDriver"
