"""Metric functions against hand-computed cases (angles in deg, times in s)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from capsule_cosim.harness.run.metrics import (
    SETTLING_BAND_DEG,
    SETTLING_DWELL_S,
    compute_metrics,
    estimate_rms_deg,
    iae_deg_s,
    overshoot_deg,
    peak_current_a,
    settling_time,
)

T = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
REF = math.radians(30.0)
BAND = math.radians(SETTLING_BAND_DEG)


def deg(*v: float) -> np.ndarray:
    """Angles in deg as an array in rad."""
    return np.radians(np.array(v, dtype=float))


def test_settling_time_enter_and_stay() -> None:
    """The settling time is the entry after the last excursion, counted from t0."""
    # outside at t = 0, 1 (36 deg), 2 inside, 3 outside (33), 4 inside
    th = deg(0, 36, 29, 33, 31)
    assert settling_time(T, th, REF, BAND, dwell=0.0) == 4.0
    assert settling_time(T, deg(0, 29, 31, 30, 30), REF, BAND, t0=1.0) == 0.0
    assert settling_time(T, deg(0, 29, 31, 30, 40), REF, BAND) is None


def test_settling_needs_a_final_stretch_of_dwell_inside_the_band() -> None:
    """A record settles only if it stays inside the band for the final dwell."""
    t = T * SETTLING_DWELL_S  # one sample per dwell
    # entered at the fourth sample: one dwell inside before the record ends
    th = deg(0, 36, 33, 31, 29)
    assert settling_time(t, th, REF, BAND) == pytest.approx(t[3])  # default dwell, just met
    assert settling_time(t, th, REF, BAND, dwell=1.5 * SETTLING_DWELL_S) is None
    # entered in the last sample: an oscillation touching the band is not settled
    assert settling_time(t, deg(0, 36, 29, 33, 31), REF, BAND) is None


def test_overshoot_from_below_and_from_above() -> None:
    """Overshoot is the excursion beyond the target on the far side from the start."""
    assert overshoot_deg(T, deg(0, 20, 35, 31, 30), REF) == pytest.approx(5.0)
    assert overshoot_deg(T, deg(90, 40, 24, 29, 30), REF) == pytest.approx(6.0)
    assert overshoot_deg(T, deg(0, 10, 20, 25, 29), REF) == 0.0


def test_iae_trapezoid() -> None:
    """IAE integrates |theta - ref| by the trapezoid rule from t0."""
    # |e| = 30, 20, 10, 0, 0 deg -> (25 + 15 + 5 + 0) deg s
    assert iae_deg_s(T, deg(0, 10, 20, 30, 30), REF) == pytest.approx(45.0)
    assert iae_deg_s(T, deg(0, 10, 20, 30, 30), REF, t0=2.0) == pytest.approx(5.0)


def test_peak_current_and_estimate_rms() -> None:
    """Peak |current| over every coil; RMS of the estimation error."""
    assert peak_current_a([np.array([0.1, -0.7]), np.array([0.5])]) == pytest.approx(0.7)
    th, est = deg(0, 0, 0, 0), deg(3, -3, 3, -3)
    assert estimate_rms_deg(T[:4], th, est) == pytest.approx(3.0)


def test_compute_metrics_keys() -> None:
    """compute_metrics gathers the metrics, counted from the control start."""
    data = {
        "time": T,
        "plant.theta": deg(0, 36, 33, 29, 31),
        "estimator.theta_hat": deg(0, 36, 33, 29, 31),
        **{f"driver.i{k}": np.array([0.0, 0.2, -0.4, 0.1, 0.0]) for k in range(1, 5)},
    }
    m = compute_metrics(data, REF, control_start=1.0)
    assert m["settling_time_s"] == 2.0 and m["settled"] is True  # inside from 3 s
    assert m["overshoot_deg"] == pytest.approx(1.0)  # from above at t0: 30 - 29
    assert m["peak_current_a"] == pytest.approx(0.4)
    assert m["estimate_rms_deg"] == 0.0
