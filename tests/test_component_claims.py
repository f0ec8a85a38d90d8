"""Numbers and behaviour the components' docstrings and parameter sources state, computed."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from capsule_cosim.components.dynamics import PitchModel, pitch_mode_hz
from capsule_cosim.components.estimators import CameraOnlyEstimator, Ekf
from capsule_cosim.components.filters import FeedbackFilterParams
from capsule_cosim.components.geometry import CapsuleGeometry
from capsule_cosim.components.parameters import CameraOnlyParams, EkfParams, PlantParams


def _meta(cls: type, name: str) -> dict[str, object]:
    return dict(next(f.metadata for f in dataclasses.fields(cls) if f.name == name))


def test_the_inertia_docstring_states_the_computed_value() -> None:
    doc = CapsuleGeometry.inertia_contact.__doc__ or ""
    stated = float(re.search(r"= ([0-9.]+e-6) kg m\^2", doc).group(1))  # type: ignore[union-attr]
    assert stated == pytest.approx(CapsuleGeometry().inertia_contact, rel=5e-3)


def test_the_notch_phase_lag_its_source_states() -> None:
    """Phase of (s^2 + w_n^2) / (s^2 + 2 zeta_n w_n s + w_n^2) at a fifth of the mode."""
    zeta = FeedbackFilterParams.notch_damping
    r = 0.2
    lag = math.degrees(math.atan2(2.0 * zeta * r, 1.0 - r * r))
    source = str(_meta(FeedbackFilterParams, "notch_damping")["source"])
    stated = float(re.search(r"adds (\d+) deg of phase lag", source).group(1))  # type: ignore[union-attr]
    assert stated == pytest.approx(lag, abs=0.5)


def test_the_low_pass_attenuation_its_source_states() -> None:
    """1 / (1 + (f / f_c)^2) of the critically damped low-pass at the pitch mode."""
    model = PitchModel.from_params(PlantParams())
    fc = FeedbackFilterParams.feedback_cutoff_hz
    source = str(_meta(FeedbackFilterParams, "feedback_cutoff_hz")["source"])
    claims = re.findall(r"(\d+(?:\.\d+)?)x (?:there|at (\d+) deg)", source)
    assert len(claims) == 3
    for factor, deg in claims:
        theta = math.radians(float(deg or 15.0))
        assert float(factor) == pytest.approx(
            1.0 + (pitch_mode_hz(model, theta) / fc) ** 2, rel=0.02
        )
    slowest = min(pitch_mode_hz(model, math.radians(d)) for d in np.arange(0.0, 30.1, 0.5))
    assert f"{slowest:.1f} Hz, the slowest on the 0-30 deg path" in source


def test_the_ekf_docstring_states_the_lever_arm_accelerometer_model() -> None:
    assert EkfParams.lever_arm_m > 0.0  # the default compensates the rigid-body motion
    assert "g sin theta - L omega^2" in (Ekf.__doc__ or "")


def _camera_only(**kwargs: float) -> tuple[float, float]:
    est = CameraOnlyEstimator(CameraOnlyParams(**kwargs))
    for k in range(100):
        t = 0.02 * k
        if k % 5 == 0:  # a 10 Hz camera watching a 0.1 rad/s ramp
            est.set_inputs(theta_cam=0.1 * t, frame=k // 5 + 1)
        est.do_step(t, 0.02)
    return est.y["theta_hat"], est.y["omega_hat"]


def test_the_velocity_window_acts_only_without_the_feedback_low_pass() -> None:
    filtered = _camera_only()
    assert _camera_only(velocity_window_s=0.5) == filtered
    assert _camera_only(velocity_window_s=0.0, window=5) == filtered
    assert _camera_only(feedback_cutoff_hz=0.0)[0] == pytest.approx(0.19)
    for name in ("velocity_window_s", "window"):
        assert "feedback_cutoff_hz = 0" in str(_meta(CameraOnlyParams, name)["description"])
    assert "velocity_window_s`` and ``window`` then do not" in (CameraOnlyEstimator.__doc__ or "")


def _ekf_rates(**kwargs: float) -> tuple[float, float]:
    """(omega_hat, y_g - bias_hat) of an EKF fed a 2 Hz gyro oscillation for 1 s."""
    ekf = Ekf(EkfParams(**kwargs))
    gyro = 0.0
    for k in range(50):
        t = 0.02 * k
        gyro = 0.3 * math.sin(2.0 * math.pi * 2.0 * t)
        ekf.set_inputs(gyro=gyro, acc_x=0.0, acc_z=9.81, imu_sample=k + 1, theta_cam=0.0, frame=1)
        ekf.do_step(t, 0.02)
    return ekf.y["omega_hat"], gyro - ekf.y["bias_hat"]


def test_the_ekf_docstring_states_its_published_rate() -> None:
    """omega_hat is y_g - bias_hat only without the feedback filter, as the docstring says."""
    filtered, raw = _ekf_rates()
    assert EkfParams.feedback_cutoff_hz > 0.0
    assert abs(filtered - raw) > 0.01  # the default publishes the low-pass's derivative
    assert _ekf_rates(feedback_cutoff_hz=0.0)[0] == raw
    doc = " ".join((Ekf.__doc__ or "").split())
    assert "omega_hat = y_g - bias_hat, var_theta" not in doc
    assert (
        "with ``feedback_cutoff_hz = 0``, theta_hat = the filter's pitch and omega_hat = y_g - bias_hat"
        in doc
    )


def test_the_geometry_docstring_states_the_distances_to_the_workspace_centre() -> None:
    from capsule_cosim.components import geometry

    p = PlantParams()
    w = geometry.workspace_center(p.capsule, p.coils)
    thetas = np.radians(np.linspace(0.0, 90.0, 181))
    centre = max(float(np.linalg.norm(p.L * geometry.body_axis(t) - w)) for t in thetas)
    magnets = [
        float(np.linalg.norm(r - w))
        for t in thetas
        for r in geometry.magnet_positions(p.capsule, float(t))
    ]
    doc = " ".join((geometry.__doc__ or "").split())
    found = re.search(
        r"the capsule centre stays within about (\d+) mm of W \(the magnet centres (\d+)-(\d+) mm\)",
        doc,
    )
    assert found is not None
    assert float(found.group(1)) == pytest.approx(centre * 1e3, abs=0.5)
    assert float(found.group(2)) == pytest.approx(min(magnets) * 1e3, abs=0.5)
    assert float(found.group(3)) == pytest.approx(max(magnets) * 1e3, abs=0.5)


def test_the_low_pass_attenuations_the_filter_docstring_and_calibration_state() -> None:
    """1 + (f / f_c)^2 of the 1 Hz low-pass, to the integer the texts round to."""
    from pathlib import Path

    from capsule_cosim.components import filters

    fc = FeedbackFilterParams.feedback_cutoff_hz
    doc = " ".join((filters.__doc__ or "").split())
    claims = re.findall(r"(\d+)x at (\d+(?:\.\d+)?) Hz", doc)
    assert len(claims) == 2
    for factor, hz in claims:
        assert float(factor) == pytest.approx(1.0 + (float(hz) / fc) ** 2, abs=0.5)
    text = (Path(__file__).resolve().parents[1] / "docs" / "calibration.md").read_text()
    found = re.search(
        r"drops to (\d+)-(\d+) rad/s .*? attenuates it (\d+)-(\d+)x instead of (\d+)x", text
    )
    assert found is not None
    lo, hi, att_lo, att_hi, pivot = (float(g) for g in found.groups())
    for w, att in ((lo, att_lo), (hi, att_hi)):
        assert att == pytest.approx(1.0 + (w / (2.0 * math.pi * fc)) ** 2, abs=0.5)
    mode = pitch_mode_hz(PitchModel.from_params(PlantParams()), math.radians(30.0))
    assert pivot == pytest.approx(1.0 + (mode / fc) ** 2, abs=0.5)
