"""Closed-loop metrics of a recorded run, as pure functions of arrays (paper IV-B).

All angles in rad on input; the results are in deg, s and A as their names say.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from capsule_cosim.components.parameters import SETTLING_BAND_DEG

SETTLING_DWELL_S = 1.0
"""Evidence of staying, s: a record counts as settled only if its final stretch inside
the band lasts this long (paper IV-A ends a trial at a "sustained oscillation within a
+-2.5 deg band"; 1 s is five periods of the 5 Hz pitch mode). Without it a lightly
damped oscillation whose envelope touches the band in the record's last cycle would
count as settled there."""


def settling_time(
    time: np.ndarray,
    theta: np.ndarray,
    ref: float,
    band: float,
    t0: float = 0.0,
    dwell: float = SETTLING_DWELL_S,
) -> float | None:
    """Time from ``t0`` after which ``|theta - ref| <= band`` for good, s; None if never.

    Parameters
    ----------
    time : ndarray
        Sample times, s (increasing).
    theta : ndarray
        Pitch, rad.
    ref : float
        Target, rad.
    band : float
        Half-width of the band, rad.
    t0 : float
        Start of the count (control start), s; only samples at ``time >= t0`` count.
    dwell : float
        Shortest final stretch inside the band that counts as staying, s.

    Returns
    -------
    float or None
        Settling time relative to ``t0``, s: the first sample time after the last
        sample outside the band, minus ``t0``; None if the record ends outside the band
        or inside it for less than ``dwell`` (not settled within the record).
    """
    sel = time >= t0 - 1e-12
    t, th = time[sel], theta[sel]
    if t.size == 0:
        return None
    outside = np.nonzero(np.abs(th - ref) > band)[0]
    entry = float(t[0]) if outside.size == 0 else None
    if outside.size and int(outside[-1]) < t.size - 1:
        entry = float(t[int(outside[-1]) + 1])
    if entry is None or float(t[-1]) - entry < dwell - 1e-9:
        return None
    return entry - t0


def overshoot_deg(time: np.ndarray, theta: np.ndarray, ref: float, t0: float = 0.0) -> float:
    """Largest excursion beyond the target on the far side from the start, deg (>= 0).

    The side is set by the pitch at ``t0``: approaching from below (0 -> 30 deg) the
    overshoot is ``max(theta) - ref``; from above (90 -> 30 deg) ``ref - min(theta)``.
    """
    sel = time >= t0 - 1e-12
    th = theta[sel]
    if th.size == 0:
        return 0.0
    direction = 1.0 if th[0] <= ref else -1.0
    return max(0.0, math.degrees(float(np.max(direction * (th - ref)))))


def iae_deg_s(time: np.ndarray, theta: np.ndarray, ref: float, t0: float = 0.0) -> float:
    """Integral of ``|theta - ref|`` from ``t0`` to the end (trapezoidal), deg s."""
    sel = time >= t0 - 1e-12
    t, err = time[sel], np.degrees(np.abs(theta[sel] - ref))
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (err[1:] + err[:-1]) * np.diff(t)))


def peak_current_a(currents: Sequence[np.ndarray]) -> float:
    """Largest ``|i|`` over all coils and samples, A."""
    return float(max((np.max(np.abs(c)) for c in currents if c.size), default=0.0))


def estimate_rms_deg(
    time: np.ndarray, theta: np.ndarray, theta_hat: np.ndarray, t0: float = 0.0
) -> float:
    """Root mean square of ``theta_hat - theta`` over samples at ``time >= t0``, deg."""
    sel = time >= t0 - 1e-12
    if not np.any(sel):
        return 0.0
    return math.degrees(float(np.sqrt(np.mean((theta_hat[sel] - theta[sel]) ** 2))))


def compute_metrics(
    data: Mapping[str, np.ndarray],
    ref: float,
    control_start: float,
    band_deg: float = SETTLING_BAND_DEG,
) -> dict[str, Any]:
    """The metrics.json content of a recorded run of the capsule loop.

    Parameters
    ----------
    data : mapping
        Recorded series: ``time``, ``plant.theta``, ``estimator.theta_hat``,
        ``driver.i1..i4`` (s, rad, A).
    ref : float
        Target pitch, rad.
    control_start : float
        Control start, s (counts start here).
    band_deg : float
        Settling band, deg.
    """
    t, th = data["time"], data["plant.theta"]
    ts = settling_time(t, th, ref, math.radians(band_deg), control_start)
    currents = [data[k] for k in (f"driver.i{j}" for j in range(1, 5)) if k in data]
    out: dict[str, Any] = {
        "settling_time_s": ts,
        "settled": ts is not None,
        "overshoot_deg": overshoot_deg(t, th, ref, control_start),
        "iae_deg_s": iae_deg_s(t, th, ref, control_start),
        "peak_current_a": peak_current_a(currents),
        "estimate_rms_deg": (
            estimate_rms_deg(t, th, data["estimator.theta_hat"], control_start)
            if "estimator.theta_hat" in data
            else None
        ),
        "final_theta_deg": math.degrees(float(th[-1])) if th.size else None,
        "target_deg": math.degrees(ref),
        "control_start_s": control_start,
        "settling_band_deg": band_deg,
        "settling_dwell_s": SETTLING_DWELL_S,
        "stop_time_s": float(t[-1]) if t.size else None,
    }
    return out
