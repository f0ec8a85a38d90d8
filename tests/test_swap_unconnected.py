"""``swap`` into a scenario where the replaced component drove an input beyond the contract.

The EKF of the fault scenarios feeds its ``age`` to the MPC; an estimator without it
leaves the MPC's ``age`` undriven, which the swap drops with the connection (the MPC
then reads its start value, 0) instead of writing a scenario that cannot load.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from test_extending import ESTIMATOR_PORTS, write_block

from capsule_cosim.harness.fmu.custom import build_component
from capsule_cosim.harness.scenarios.swap import swap
from capsule_cosim.harness.ssp import load_scenario


@pytest.mark.slow
def test_an_estimator_without_age_swaps_into_a_fault_scenario(tmp_path: Path) -> None:
    src = write_block(tmp_path, "PlainEstimator", *ESTIMATOR_PORTS.values())
    fmu = build_component(f"{src}:PlainEstimator", dest=tmp_path)
    lines: list[str] = []
    out = tmp_path / "plain_imu_loss.ssp"
    done = swap("fault_imu_loss_ekf", "estimator", fmu, out, log=lines.append)
    assert out.is_file()
    assert "dropped connection estimator.age -> controller.age" in "\n".join(lines)
    assert "connector controller.age" in done.dropped
    assert any(
        line.startswith("dropped connector controller.age (no longer connected") for line in lines
    )
    loaded = load_scenario(out)
    try:
        ctl = loaded.scenario.component("controller")
        assert "age" not in {k.name for k in ctl.connectors}
        assert "var_theta" in {k.name for k in ctl.connectors}  # still driven: kept
    finally:
        loaded.cleanup()


@pytest.mark.slow
def test_a_variable_beyond_the_contract_of_another_causality_is_not_the_connector(
    tmp_path: Path,
) -> None:
    """An estimator with an input ``age`` (the EKF's ``age`` is an output) fits the slot;
    the swap drops the EKF's output connector and its connection instead of writing a
    scenario whose connector contradicts the FMU."""
    inputs = [*ESTIMATOR_PORTS["inputs"], ("age", "s", "Real")]
    src = write_block(tmp_path, "AgeInput", inputs, ESTIMATOR_PORTS["outputs"])
    fmu = build_component(f"{src}:AgeInput", dest=tmp_path)
    lines: list[str] = []
    out = tmp_path / "age_input.ssp"
    done = swap("fault_imu_loss_ekf", "estimator", fmu, out, log=lines.append)
    assert out.is_file()
    assert "connector estimator.age" in done.dropped
    assert "connection estimator.age -> controller.age" in done.dropped
    loaded = load_scenario(out)
    try:
        est = loaded.scenario.component("estimator")
        assert "age" not in {k.name for k in est.connectors}
    finally:
        loaded.cleanup()
