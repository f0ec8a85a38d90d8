"""The machine a benchmark ran on: CPU, cores, load, Python and package versions."""

from __future__ import annotations

import contextlib
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = ("fmpy", "libcosimpy", "osqp", "numpy", "scipy", "pythonfmu")
"""Distributions whose versions are recorded (None when not installed)."""


def load_average() -> list[float] | None:
    """1, 5 and 15 min load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _cpuinfo() -> tuple[str | None, int | None]:
    """(model name, physical cores) from ``/proc/cpuinfo`` (None where unavailable)."""
    model: str | None = None
    physical: set[tuple[str, str]] = set()
    with contextlib.suppress(OSError):
        phys_id = ""
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key, value = key.strip(), value.strip()
            if key == "model name" and model is None:
                model = value
            elif key == "physical id":
                phys_id = value
            elif key == "core id":
                physical.add((phys_id, value))
    return model, len(physical) or None


def machine_info() -> dict[str, Any]:
    """CPU model, cores (logical, physical, usable), load, platform and package versions."""
    model, physical = _cpuinfo()
    versions: dict[str, str | None] = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    try:
        usable: int | None = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = None
    return {
        "cpu_model": model or platform.processor() or None,
        "logical_cores": os.cpu_count(),
        "physical_cores": physical,
        "usable_cores": usable,
        "load_average_start": load_average(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": versions,
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
