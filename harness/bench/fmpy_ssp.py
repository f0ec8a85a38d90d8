"""Run an archive with FMPy's own SSP simulator, for the compatibility check.

``fmpy.ssp.simulate_ssp`` ignores the SSD's ParameterBindings, so its
``parameter_set`` is filled here from the archive's ``.ssv`` files with names
``component.variable``. Its quirks (FIELD_NOTES): one global step for every
component, Jacobi exchange (each input lags its source by one step), every
connector starts at 0.0 instead of the source's start value, and row ``t`` holds
the outputs of ``t + h``. With 1 ms steps and the components' own sample clocks the
trajectory still agrees with the master's to within a few tenths of a degree over
the first seconds (tests/test_ssp_fmpy.py states the tolerance).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
from capsule_cosim.harness.ssp import NS


def parameter_set_from_archive(archive: Path) -> object:
    """An ``fmpy.ssp.ssd.ParameterSet`` with every ``.ssv`` value bound in the SSD."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssv
    from lxml import etree

    with zipfile.ZipFile(archive) as zf:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
    ps = ParameterSet(name="from-ssv")
    for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
        for b in comp.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            src = b.get("source")
            if src is None:
                continue
            for p in read_ssv(str(archive), resource=src).parameters:
                q = Parameter(name=f"{comp.get('name')}.{p.name}")
                q.type, q.value = p.type, p.value
                ps.parameters.append(q)
    return ps


def simulate_with_fmpy(archive: Path, stop_time: float, step: float = 1e-3) -> np.ndarray:
    """``fmpy.ssp.simulate_ssp`` of an archive with its .ssv parameters; structured array."""
    from fmpy.ssp.simulation import simulate_ssp

    return simulate_ssp(  # type: ignore[no-any-return]
        str(archive),
        stop_time=stop_time,
        step_size=step,
        parameter_set=parameter_set_from_archive(archive),
    )
