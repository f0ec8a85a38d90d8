"""Run an archive with FMPy's own SSP simulator, for the compatibility check.

``fmpy.ssp.simulate_ssp`` ignores the SSD's ParameterBindings, so its
``parameter_set`` is filled here from the archive's ``.ssv`` files (as read by
:func:`capsule_cosim.harness.ssp.read_ssp`) with names ``component.variable``. Its
behaviour differs from this master's: one global step for every component, Jacobi
exchange (each input lags its source by one step), every connector starts at 0.0
instead of the source's start value, and row ``t`` holds the outputs of ``t + h``.
With 1 ms steps and the components' own sample clocks the trajectory still agrees
with the master's to within a few tenths of a degree over the first seconds
(tests/test_ssp_fmpy.py states the tolerance).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import Parameter, ParameterSet

from capsule_cosim.harness.ssp import read_ssp


def parameter_set_from_archive(archive: Path) -> ParameterSet:
    """An ``fmpy.ssp.ssd.ParameterSet`` with every ``.ssv`` value bound in the SSD."""
    ps = ParameterSet(name="from-ssv")
    for comp in read_ssp(archive).components:
        for ssv in comp.parameter_sets:
            for p in ssv.parameters:
                q = Parameter(name=f"{comp.name}.{p.name}")
                q.type, q.value = p.type, p.text
                ps.parameters.append(q)
    return ps


def simulate_with_fmpy(archive: Path, stop_time: float, step: float = 1e-3) -> np.ndarray:
    """``fmpy.ssp.simulate_ssp`` of an archive with its .ssv parameters; structured array.

    Parameters
    ----------
    archive : Path
        ``.ssp`` archive.
    stop_time : float
        Stop time, s.
    step : float
        FMPy's one global communication step, s.
    """
    return simulate_ssp(  # type: ignore[no-any-return]
        str(archive),
        stop_time=stop_time,
        step_size=step,
        parameter_set=parameter_set_from_archive(archive),
    )
