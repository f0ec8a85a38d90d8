"""Defaults that repeat a parameter take it from its one home, so the two cannot drift.

The checks are by identity (``is``): a default that repeats the value as a literal of
its own equals the home today but would stay behind when the home changes.
"""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest

from capsule_cosim.components.closed_loop import LoopConfig
from capsule_cosim.components.dynamics import PitchModel
from capsule_cosim.components.parameters import (
    SETTLING_BAND_DEG,
    THETA_REF,
    DriverParams,
    ScheduleParams,
)
from capsule_cosim.components.schedule import CONTROLLER_INPUTS
from capsule_cosim.harness.analysis.loop_case import LoopCase
from capsule_cosim.harness.paper.document import Settings
from capsule_cosim.harness.paper.figures import plot_estimate, plot_maneuver
from capsule_cosim.harness.run import session


def _default(cls: type, name: str) -> object:
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


def test_the_target_has_one_home() -> None:
    assert math.radians(30.0) == THETA_REF  # paper IV-B: both manoeuvres end at 30 deg
    port = next(p for p in CONTROLLER_INPUTS if p.name == "theta_ref")
    assert port.start is THETA_REF
    assert _default(LoopConfig, "theta_ref") is THETA_REF
    assert _default(LoopCase, "theta_ref") is THETA_REF
    assert session.DEFAULT_TARGET_RAD is THETA_REF


def test_the_pitch_model_takes_the_drivers_time_constant() -> None:
    assert _default(PitchModel, "tau_c") is DriverParams.tau_c
    assert inspect.signature(PitchModel.from_params).parameters["tau_c"].default is (
        DriverParams.tau_c
    )


def test_the_settling_band_has_one_home() -> None:
    """The metrics, the fault scenarios' verdict and the report use one band."""
    from capsule_cosim.harness.run import metrics
    from capsule_cosim.harness.scenarios import faults

    assert SETTLING_BAND_DEG == 2.5  # paper IV-B: +-2.5 deg
    assert metrics.SETTLING_BAND_DEG is SETTLING_BAND_DEG
    assert faults.SETTLING_BAND_DEG is SETTLING_BAND_DEG
    assert inspect.signature(metrics.compute_metrics).parameters["band_deg"].default is (
        SETTLING_BAND_DEG
    )


def test_the_report_takes_the_settling_band_and_control_start_from_their_homes() -> None:
    assert _default(Settings, "band_deg") is SETTLING_BAND_DEG
    assert _default(Settings, "control_start") is ScheduleParams.control_start_s
    for plot in (plot_maneuver, plot_estimate):
        assert inspect.signature(plot).parameters["band_deg"].default is SETTLING_BAND_DEG


def _help(command: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> str:
    from capsule_cosim.harness.cli.main import main

    monkeypatch.setenv("COLUMNS", "400")  # one option a line
    with pytest.raises(SystemExit):
        main([*command.split(), "--help"])
    return capsys.readouterr().out


def test_lut_help_states_the_geometry_defaults(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The defaults ``lut generate --help`` names are those the FE model takes."""
    from capsule_cosim.components.geometry import CoilGeometry, MagnetGeometry
    from capsule_cosim.components.magnetics import fe_model
    from capsule_cosim.harness.cli import lut

    monkeypatch.setattr(CoilGeometry, "core_relative_permeability", 812.0)
    monkeypatch.setattr(MagnetGeometry, "remanence", 1.31)
    monkeypatch.setattr(lut, "PAPER_STEP_DEG", 7.5)
    text = _help("lut generate", monkeypatch, capsys)
    assert "permeability (default 812)" in text
    assert "Br, T (default 1.31)" in text
    assert "deg (default 7.5)" in text
    assert fe_model.PAPER_STEP_DEG == 5.0 and np.allclose(  # the paper's 5 deg grid
        np.degrees(fe_model.PAPER_GRID), np.arange(0.0, 90.1, 5.0)
    )


def test_analyze_help_states_the_analysis_defaults(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The defaults ``analyze --help`` names are those the analysis takes."""
    from capsule_cosim.harness.cli import analyze

    monkeypatch.setattr(analyze, "DEFAULT_MPC_RATES", (3.0, 40.0))
    monkeypatch.setattr(analyze, "DEFAULT_CAMERA_RATES", (0.5, 60.0))
    monkeypatch.setattr(analyze, "PAPER_DELAY_SEARCH_S", 4.0)
    monkeypatch.setattr(analyze, "MAP_DELAY_SEARCH_S", 0.5)
    text = _help("analyze", monkeypatch, capsys)
    assert "MPC rates, Hz (default: 3..40)" in text
    assert "hold rates, Hz (default: 0.5..60)" in text
    assert "(default: 4 for the paper cases, 0.5 for the map)" in text


def test_the_native_plant_takes_the_rest_speed_from_the_python_plant() -> None:
    """The C plant's rest speed at the stops is generated from :data:`REST_SPEED`."""
    from capsule_cosim.components.plant import REST_SPEED
    from capsule_cosim.harness.fmu.native.build import C_DIR
    from capsule_cosim.harness.fmu.native.codegen import NATIVE_MODELS, constants

    assert constants(NATIVE_MODELS["CapsulePlantNative"])["PLANT_REST_SPEED"] is REST_SPEED
    source = (C_DIR / "plant.c").read_text()
    assert "#define PLANT_REST_SPEED" not in source and "PLANT_REST_SPEED" in source


def test_the_ekf_propagates_at_the_imu_rate_from_its_home() -> None:
    from capsule_cosim.components.parameters import EkfParams, ImuParams

    # Both live in one module, whose equal float literals CPython merges into one
    # object: identity alone cannot tell a repeated literal, the source names the home.
    field = next(f for f in dataclasses.fields(EkfParams) if f.name == "rate_hz")
    assert field.default is ImuParams.rate_hz
    assert field.metadata["source"] == "= ImuParams.rate_hz"


def test_the_run_figure_takes_the_settling_band_from_its_home() -> None:
    """trajectory.png draws the band the metrics count settling in."""
    from capsule_cosim.harness.run.figures import plot_trajectory

    default = inspect.signature(plot_trajectory).parameters["band_deg"].default
    assert default is SETTLING_BAND_DEG


def test_the_pid_example_takes_the_mpc_limits_and_the_schedule_from_their_homes() -> None:
    """examples/pid_controller.py states its limits as the MPC's: it reads them there."""
    import sys
    from pathlib import Path

    from capsule_cosim.components.parameters import MpcParams, PlantParams

    examples = Path(__file__).resolve().parents[1] / "examples"
    sys.path.insert(0, str(examples))
    try:
        from pid_controller import PidController, PidParams
    finally:
        sys.path.remove(str(examples))
    assert _default(PidParams, "u_max") is MpcParams.u_max
    assert _default(PidParams, "alpha") is PlantParams.alpha
    assert _default(PidParams, "control_start_s") is ScheduleParams.control_start_s
    assert _default(PidParams, "slew_a_per_s") == MpcParams.du_max / MpcParams.design_period_s
    slew_field = next(f for f in dataclasses.fields(PidParams) if f.name == "slew_a_per_s")
    assert slew_field.metadata["source"].startswith(
        "= MpcParams.du_max / MpcParams.design_period_s"
    )
    port = next(p for p in PidController.INPUTS if p.name == "theta_ref")
    assert port.start is THETA_REF
