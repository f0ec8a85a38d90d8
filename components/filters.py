"""Pre-sampling low-pass of the pitch fed back to the controller.

The pitch mode of the capsule near 30 deg is fast and very lightly damped (about
5 Hz, damping ratio of a few 1e-3, from the contact's rolling resistance). A 6-10 Hz
controller whose measurement is 100-150 ms old (paper II-D) cannot know that mode's
phase, so any loop gain at the mode adds damping of an unknown sign, and with a
resonance of quality factor ``1/(2 zeta)`` of a few hundred even a small gain can
destabilise it. The estimator therefore publishes the slow part of the pitch: its
estimate through a critically damped second-order low-pass, run at the estimator's
own sample rate, *before* the controller samples it (a filter after a 10 Hz sampler
could not remove a 5 Hz component: it would already be aliased). The rate estimate
is the filter's own derivative state, so it is the slow rate too.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm


class CriticalLowPass:
    """Critically damped second-order low-pass ``y'' = w^2 (x - y) - 2 w y'``.

    Exact zero-order-hold discretisation over each update interval (the input is
    held between samples), so the filter is the same at any sample rate.

    Parameters
    ----------
    cutoff_hz : float
        Natural frequency ``w / 2 pi``, Hz; 0 passes the input through (no filter).
    """

    def __init__(self, cutoff_hz: float) -> None:
        self.w = 2.0 * math.pi * cutoff_hz
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.state: np.ndarray | None = None
        self.t_last: float | None = None
        self._held = 0.0  # the input held since the last update

    def reset(self, value: float, rate: float = 0.0, t: float | None = None) -> None:
        """Start at ``value`` (rad) with derivative ``rate`` (rad/s) at time ``t`` (s)."""
        self.state = np.array([value, rate])
        self.t_last = t
        self._held = value

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(dt, 12)
        hit = self._cache.get(key)
        if hit is None:
            w = self.w
            a = np.array([[0.0, 1.0, 0.0], [-w * w, -2.0 * w, w * w], [0.0, 0.0, 0.0]])
            m = expm(a * dt)
            hit = (m[:2, :2].copy(), m[:2, 2].copy())
            if len(self._cache) < 64:
                self._cache[key] = hit
        return hit

    def update(self, x: float, t: float) -> tuple[float, float]:
        """Advance to time ``t`` (s) with input ``x`` held since the last update.

        Returns
        -------
        (y, y') : tuple of float
            The filtered value and its derivative at ``t``.
        """
        if self.w == 0.0:
            return x, 0.0
        if self.state is None or self.t_last is None:
            self.reset(x, 0.0, t)
            return x, 0.0
        dt = t - self.t_last
        if dt > 0.0:
            ad, bd = self._transition(dt)
            self.state = ad @ self.state + bd * self._held
        self.t_last = t
        self._held = x
        return float(self.state[0]), float(self.state[1])
