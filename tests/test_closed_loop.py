"""The reference loop of ``components.closed_loop`` is the loop whose claims are judged.

The paper's claims are checked once, in ``tests/test_reproduce_claims.py``, on the
metrics of the session's 20 s reproduction (the co-simulation master, in-process
backend; the ``paper_reproduction`` fixture of ``conftest.py``). The calibration of
``components/parameters/`` runs the plain reference loop
(:func:`capsule_cosim.components.closed_loop.run_closed_loop`) instead. These tests tie
the two on the first seconds of each shared run: for the MPC strategies the reference
loop's trajectory is the co-simulated one bit for bit, so the claims judged on the
co-simulation are the claims of the calibrated loop. The co-simulated on-off logic
publishes its command at the end of its 10 ms communication step, which the reference
loop does not; the two agree up to the control start.
"""

from __future__ import annotations

import numpy as np
import pytest

from capsule_cosim.components.closed_loop import paper_config, run_closed_loop
from capsule_cosim.harness.paper.claims import MANEUVERS, STRATEGIES
from capsule_cosim.harness.paper.reproduce import Reproduction

PREFIX_S = 2.0
"""Length of the reference runs compared with the shared 20 s runs, s."""
STEP_S = 1e-3
"""Sample step of the reference loop and of the recorded co-simulation, s."""
SERIES = {"plant.theta": "theta", "driver.i1": "i1"}
"""Co-simulation series -> reference-loop series compared."""
MPC_SCENARIOS = [f"{s}_{m}" for s in STRATEGIES if s != "onoff" for m in MANEUVERS]


def reference(strategy: str, maneuver: str, stop: float) -> dict[str, np.ndarray]:
    """The reference loop of one paper scenario over ``[0, stop]`` s."""
    return run_closed_loop(paper_config(strategy, maneuver), stop_time=stop, step=STEP_S)


@pytest.mark.slow
@pytest.mark.parametrize("name", MPC_SCENARIOS)
def test_reference_loop_is_the_cosimulated_trajectory(
    paper_reproduction: Reproduction, name: str
) -> None:
    """MPC strategies: the reference loop's pitch and current are the shared run's."""
    run = paper_reproduction.runs[name]
    ref = reference(run.strategy, run.maneuver, PREFIX_S)
    n = ref["time"].size
    assert run.series["time"][n - 1] == pytest.approx(PREFIX_S)
    for cosim, plain in SERIES.items():
        assert np.array_equal(run.series[cosim][:n], ref[plain]), cosim


@pytest.mark.slow
@pytest.mark.parametrize("maneuver", MANEUVERS)
def test_onoff_reference_loop_agrees_until_control_start(
    paper_reproduction: Reproduction, maneuver: str
) -> None:
    """On-off: the same trajectory (pre-actuation included) up to the control start."""
    run = paper_reproduction.runs[f"onoff_{maneuver}"]
    ref = reference("onoff", maneuver, PREFIX_S)
    k0 = round(run.control_start / STEP_S)
    assert 0 < k0 < ref["time"].size
    for cosim, plain in SERIES.items():
        assert np.array_equal(run.series[cosim][: k0 + 1], ref[plain][: k0 + 1]), cosim


def test_same_seeds_same_bits() -> None:
    """The reference loop is deterministic: two runs give the same bits."""
    a = reference("mpc_ekf_cam1", "0to30", 3.0)
    b = reference("mpc_ekf_cam1", "0to30", 3.0)
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].tobytes() == b[key].tobytes(), key
