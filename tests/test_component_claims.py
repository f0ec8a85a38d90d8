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
