"""Pre-sampling filter of the pitch fed back to the controller: a low-pass and a notch.

The pitch mode of the capsule is fast and very lightly damped (1.8-5.3 Hz between
0 and 30 deg on the diagonal pair, damping ratio of a few 1e-3, from the contact's
rolling resistance), and its frequency moves with the pitch. A 6-10 Hz controller
whose measurement is 100-150 ms old (paper III-C) cannot know that mode's phase, so any
loop gain at the mode adds damping of an unknown sign, and with a resonance of quality
factor ``1/(2 zeta)`` of a few hundred even a small gain destabilises it. Near the
surface a current ripple of a milliampere at the mode is enough: the holding current
is so flat there that the static gain reaches 250 deg/A.

The estimator therefore publishes the slow part of the pitch: its estimate through a
notch at the pitch mode of the operating point and a critically damped second-order
low-pass, run at the estimator's own sample rate, *before* the controller samples it
(a filter after a 10 Hz sampler could not remove a 5 Hz component: it would already be
aliased). The low-pass attenuates everything above the slow loop (the mode 7x at
2.4 Hz, 29x at 5.3 Hz); the notch removes what is left at the mode, whose frequency is
known from the plant model (:func:`components.dynamics.pitch_mode_hz`). The published
rate is the low-pass's own derivative state, so it is the slow rate too.

One continuous-time system (:func:`feedback_filter_system`) defines the filter for
the component and for the linear analysis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import Parameters, parameter


@dataclass(frozen=True)
class FeedbackFilterParams(Parameters):
    """The estimator's pre-sampling filter on theta_hat and omega_hat."""

    feedback_cutoff_hz: float = parameter(
        1.0,
        "Hz",
        "natural frequency of the critically damped low-pass on theta_hat, omega_hat (0: none)",
        "design: a third of the pitch mode at 15 deg (2.9 Hz), so the mode reaches the "
        "controller attenuated 9.2x there, 4.3x at 0 deg (1.8 Hz, the slowest on the 0-30 deg "
        "path) and 29x at 30 deg; the notch removes what is left at the target "
        "(docs/calibration.md)",
        low=0.0,
    )
    notch_hz: float = parameter(
        5.29,
        "Hz",
        "centre of the notch before the low-pass: the pitch mode at the operating point "
        "(0: no notch)",
        "derived: components.dynamics.pitch_mode_hz at the paper's 30 deg target on the "
        "diagonal pair; components.closed_loop.retarget sets it for another target",
        low=0.0,
        tunable=True,  # a reference step moves the mode: the notch follows it
    )
    notch_damping: float = parameter(
        0.5,
        "1",
        "damping ratio zeta_n of the notch's poles: its -3 dB width is 2 zeta_n times its centre",
        "design: +-50 % covers the model's error on the mode (the rim contact's 10-15 % "
        "lower mode) and adds 12 deg of phase lag at a fifth of the mode",
        low=0.0,
        low_open=True,
    )


def feedback_filter_system(
    cutoff_hz: float, notch_hz: float = 0.0, notch_damping: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time ``(A, b)`` of the filter, ``s' = A s + b x``.

    States ``[y, y']`` of the low-pass ``y'' = w^2 (n - y) - 2 w y'``, then, with a
    notch, ``[q, q']`` of ``q'' = x - w_n^2 q - 2 zeta_n w_n q'``, whose output
    ``n = x - 2 zeta_n w_n q'`` is ``(s^2 + w_n^2) / (s^2 + 2 zeta_n w_n s + w_n^2)`` of
    the input x. Without a notch, ``n = x``.

    Parameters
    ----------
    cutoff_hz : float
        Low-pass natural frequency ``w / 2 pi``, Hz (> 0).
    notch_hz : float
        Notch centre ``w_n / 2 pi``, Hz (0: no notch).
    notch_damping : float
        zeta_n, 1.
    """
    w = 2.0 * math.pi * cutoff_hz
    if notch_hz <= 0.0:
        A = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
        return A, np.array([0.0, w * w])
    wn = 2.0 * math.pi * notch_hz
    zn = 2.0 * notch_damping * wn
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-w * w, -2.0 * w, 0.0, -w * w * zn],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, -wn * wn, -zn],
        ]
    )
    return A, np.array([0.0, w * w, 0.0, 1.0])


def feedback_filter_step(
    cutoff_hz: float, notch_hz: float, notch_damping: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold ``(A_d, b_d)`` over ``dt`` (s): ``s+ = A_d s + b_d x``."""
    # imported here: the parameters (imported by every component) need no scipy
    from scipy.linalg import expm

    A, b = feedback_filter_system(cutoff_hz, notch_hz, notch_damping)
    n = A.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n], m[:n, n] = A, b
    e = expm(m * dt)
    return e[:n, :n].copy(), e[:n, n].copy()


def feedback_filter_rest(value: float, rate: float, notch_hz: float) -> np.ndarray:
    """The filter's state with output ``value`` and derivative ``rate`` and the notch at
    rest under a held input ``value`` (``q = value / w_n^2``)."""
    if notch_hz <= 0.0:
        return np.array([value, rate])
    wn = 2.0 * math.pi * notch_hz
    return np.array([value, rate, value / (wn * wn), 0.0])


class FeedbackFilter:
    """The notch and low-pass of :func:`feedback_filter_system`, sampled.

    Exact zero-order-hold discretisation over each update interval (the input is
    held between samples), so the filter is the same at any sample rate.

    Parameters
    ----------
    cutoff_hz : float
        Low-pass natural frequency, Hz; 0 passes the input through (no filter).
    notch_hz : float
        Notch centre, Hz; 0: the low-pass alone.
    notch_damping : float
        zeta_n of the notch, 1.
    """

    def __init__(self, cutoff_hz: float, notch_hz: float = 0.0, notch_damping: float = 0.5) -> None:
        self.w = 2.0 * math.pi * cutoff_hz
        self.cutoff_hz, self.notch_hz, self.notch_damping = cutoff_hz, notch_hz, notch_damping
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.state: np.ndarray | None = None
        self.t_last: float | None = None
        self._held = 0.0  # the input held since the last update

    @classmethod
    def from_params(cls, p: FeedbackFilterParams) -> FeedbackFilter:
        """The filter of an estimator's parameters."""
        return cls(p.feedback_cutoff_hz, p.notch_hz, p.notch_damping)

    def reset(self, value: float, rate: float = 0.0, t: float | None = None) -> None:
        """Start at rest at ``value`` (rad) with derivative ``rate`` (rad/s) at time ``t`` (s)."""
        self.state = feedback_filter_rest(value, rate, self.notch_hz)
        self.t_last = t
        self._held = value

    def retune(self, notch_hz: float) -> None:
        """Move the notch's centre to ``notch_hz`` (Hz; 0: no notch) now: the low-pass
        keeps its output and derivative, and the notch restarts at rest under the held
        input, so the filtered estimate stays continuous."""
        self.notch_hz = notch_hz
        self._cache.clear()
        if self.state is not None:
            kept = self.state[:2].copy()
            self.state = feedback_filter_rest(self._held, 0.0, notch_hz)
            self.state[:2] = kept

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(dt, 12)
        hit = self._cache.get(key)
        if hit is None:
            hit = feedback_filter_step(self.cutoff_hz, self.notch_hz, self.notch_damping, dt)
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


class FilteredEstimate:
    """Mixin of the estimator Blocks whose published estimate passes their
    :class:`FeedbackFilter` (``feedback``), set by their :class:`FeedbackFilterParams`
    (``params``): a new ``notch_hz`` between steps moves the notch at once."""

    def retuned(self, name: str) -> None:
        """Take a tuned ``notch_hz`` into the running filter."""
        if name == "notch_hz":
            # read by name: the estimator types its own ``feedback`` and ``params``
            feedback: FeedbackFilter = getattr(self, "feedback")  # noqa: B009
            params: FeedbackFilterParams = getattr(self, "params")  # noqa: B009
            feedback.retune(params.notch_hz)
