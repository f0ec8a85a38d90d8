"""Initialization Mode: the outputs an importer reads there are the initial ones.

FMI 2.0 lets an importer read the InitialUnknowns (here every output, depending on the
parameters only) between fmi2EnterInitializationMode and fmi2ExitInitializationMode,
as masters that propagate initial values do; they must be what the FMU starts from,
not the outputs' start values.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from test_fmu_support import built_fmus

from capsule_cosim.harness.fmu.native import build_native_fmus, skip_reason

PARAMS = {
    "CapsulePlant": {"theta0": 0.5},
    "Ekf": {"theta0": 0.3},
    "CameraOnlyEstimator": {"theta0": 0.3},
}
"""A parameter that moves an initial output away from its start value, per FMU."""


def _initial_outputs(path: Path, params: dict[str, float], set_in_init: bool) -> tuple:
    """(outputs read in Initialization Mode, outputs read after it), by name."""
    md = read_model_description(str(path))
    vr = {v.name: v for v in md.modelVariables}
    outs = [v for v in md.modelVariables if v.causality == "output"]
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(path)),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="init",
    )
    fmu.instantiate()
    try:

        def read() -> dict[str, float]:
            return {
                v.name: float(
                    fmu.getReal([v.valueReference])[0]
                    if v.type == "Real"
                    else fmu.getInteger([v.valueReference])[0]
                )
                for v in outs
            }

        fmu.setupExperiment(startTime=0.0)
        if not set_in_init:
            for name, value in params.items():
                fmu.setReal([vr[name].valueReference], [value])
        fmu.enterInitializationMode()
        if set_in_init:
            read()  # a read before the parameters are set must not freeze the values
            for name, value in params.items():
                fmu.setReal([vr[name].valueReference], [value])
        during = read()
        fmu.exitInitializationMode()
        after = read()
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return during, after


@pytest.mark.parametrize("set_in_init", [False, True])
@pytest.mark.parametrize("name", sorted(PARAMS))
def test_python_fmu_gives_its_initial_outputs_in_initialization_mode(
    tmp_path_factory: pytest.TempPathFactory, name: str, set_in_init: bool
) -> None:
    fmu = built_fmus(tmp_path_factory.getbasetemp())[name]
    during, after = _initial_outputs(fmu, PARAMS[name], set_in_init)
    assert during == after
    assert during["theta" if name == "CapsulePlant" else "theta_hat"] == PARAMS[name]["theta0"]


@pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))
@pytest.mark.parametrize("set_in_init", [False, True])
def test_native_plant_gives_its_initial_outputs_in_initialization_mode(
    tmp_path: Path, set_in_init: bool
) -> None:
    fmu = build_native_fmus(tmp_path, ["CapsulePlantNative"]).fmus["CapsulePlantNative"]
    during, after = _initial_outputs(fmu, {"theta0": 0.5}, set_in_init)
    assert during == after
    assert during["theta"] == 0.5
    assert during["f_x"] == pytest.approx(9.81 * math.sin(0.5))


def test_refused_parameters_leave_the_start_values_in_initialization_mode(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    fmu = built_fmus(tmp_path_factory.getbasetemp())["CapsulePlant"]
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(fmu)),
        modelIdentifier="CapsulePlant",
        instanceName="bad",
    )
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=0.0)
        slave.setReal([vr["theta0"], vr["substep_s"]], [0.5, -1.0])  # substep refused
        slave.enterInitializationMode()
        assert slave.getReal([vr["theta"], vr["f_z"]]) == [0.0, 9.81]
    finally:
        slave.freeInstance()
