"""Shared helpers of the FMU tests (no tests here): one build per session, an fmpy driver."""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from capsule_cosim.harness.fmu.build import build_fmus

_BUILT: dict[str, Path] = {}
NEEDS_PEER = ("LabviewLink",)
"""FMUs that cannot run alone: the link needs a peer (tests/test_link_*.py run it)."""


def built_fmus(root: Path) -> dict[str, Path]:
    """All eight FMUs, built once per session under ``root`` (a pytest temp folder)."""
    if not _BUILT:
        _BUILT.update(build_fmus(root / "fmus"))
    return dict(_BUILT)


class FmuRun:
    """One FMU instance driven through fmpy's FMU2Slave, variables by name."""

    def __init__(
        self,
        path: Path,
        params: dict[str, float] | None = None,
        log: list[tuple[int, str]] | None = None,
        start_time: float = 0.0,
    ) -> None:
        self.md = read_model_description(str(path))
        self.unzip = extract(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        callbacks = None
        if log is not None:

            def logger(env: Any, name: bytes, status: int, category: bytes, msg: bytes) -> None:
                log.append((int(status), msg.decode("utf-8", "replace")))

            self._logger = fmi2CallbackLoggerTYPE(logger)  # keep a reference
            callbacks = fmi2CallbackFunctions()
            callbacks.logger = self._logger
            callbacks.allocateMemory = defaultCallbacks.allocateMemory
            callbacks.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.unzip,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName="test",
        )
        self.fmu.instantiate(callbacks=callbacks, loggingOn=log is not None)
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        for name, value in (params or {}).items():
            self.set(name, value)
        self.fmu.exitInitializationMode()

    def names(self, causality: str) -> list[str]:
        """Variable names of a causality, in model-description order."""
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def set(self, name: str, value: float) -> None:
        """Set a Real or Integer variable."""
        v = self.vars[name]
        if v.type == "Integer":
            self.fmu.setInteger([v.valueReference], [int(value)])
        else:
            self.fmu.setReal([v.valueReference], [float(value)])

    def get(self, name: str) -> float:
        """Value of a Real or Integer variable, as float."""
        v = self.vars[name]
        if v.type == "Integer":
            return float(self.fmu.getInteger([v.valueReference])[0])
        return float(self.fmu.getReal([v.valueReference])[0])

    def outputs(self) -> dict[str, float]:
        """All outputs by name."""
        return {n: self.get(n) for n in self.names("output")}

    def step(self, t: float, h: float) -> int:
        """Raw fmi2DoStep status (0 ok, 2 discard, ...), never raising."""
        return int(self.fmu.dll.fmi2DoStep(self.fmu.component, t, h, 1))

    def close(self) -> None:
        """Terminate, free, delete the extracted folder."""
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.unzip, ignore_errors=True)


def input_signal(name: str, t: float) -> float:
    """A deterministic, bounded test input for port ``name`` at time ``t`` (s)."""
    if name == "frame":
        return float(math.floor(t / 0.1))
    if name == "imu_sample":  # one IMU sample delivered from the start, then one per 20 ms
        return float(math.floor(t / 0.02 + 1e-9) + 1)
    if name == "theta_ref":
        return math.radians(30.0)
    if name in ("f_z", "acc_z"):
        return 9.81 * math.cos(0.3 + 0.2 * math.sin(3.0 * t))
    if name.startswith(("i", "u")) and name[1:].isdigit():
        k = int(name[1:])
        return 0.6 * (k % 2) * (1.0 + 0.3 * math.sin(2.0 * t + k))
    return 0.3 + 0.2 * math.sin(3.0 * t + len(name))


def temp_copy_of_sources() -> Path:
    """A temporary copy of ``components/`` and ``fmus/`` (caller deletes it)."""
    repo = Path(__file__).resolve().parents[1]
    root = Path(tempfile.mkdtemp(prefix="capsule_src_"))
    for sub in ("components", "fmus"):
        shutil.copytree(repo / sub, root / sub, ignore=shutil.ignore_patterns("__pycache__"))
    return root
