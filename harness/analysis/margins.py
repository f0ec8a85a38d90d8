"""Margins of the sampled loop: the exact lifted gain range and an LTI approximation.

:func:`lifted_gain_margin` bisects a gain on the plant input of the exact lifted model.
:func:`control.margin` needs an LTI loop: :func:`loop_transfer` rebuilds the loop broken
at the plant input at the MPC rate, with the hold and the estimator replaced by their
mean measurement delays (:func:`equivalent_delays`; modified z-transform, exact for a
pure delay), for the margins and the Bode plot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
from scipy.linalg import expm

from capsule_cosim.harness.analysis.lifted_loop import LiftedLoop, lifted_loop
from capsule_cosim.harness.analysis.linearise import linear_plant
from capsule_cosim.harness.analysis.loop_case import LoopCase


def lifted_gain_margin(case: LoopCase, k_max: float = 20.0, iters: int = 18) -> tuple[float, float]:
    """Gain margin of the exact lifted loop: the range (k_low, k_high) of a gain k on the
    plant input for which the loop stays stable (k = 1 nominal), by bisection.

    k_low = 0 when the open loop is stable; nan bounds when the nominal loop is unstable.
    """
    if not lifted_loop(case).stable:
        return math.nan, math.nan

    def stable(k: float) -> bool:
        return lifted_loop(case, input_gain=k).stable

    def bisect(lo: float, hi: float, lo_stable: bool) -> float:
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            if stable(mid) == lo_stable:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    k_high = math.inf if stable(k_max) else bisect(1.0, k_max, True)
    k_low = 0.0 if stable(1e-6) else bisect(1e-6, 1.0, False)
    return k_low, k_high


def _delay(n: int, ts: float) -> control.StateSpace:
    """z^-n as a discrete state space (n >= 0)."""
    if n == 0:
        return control.ss([], [], [], [[1.0]], dt=ts)
    A = np.eye(n, k=-1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, n))
    C[0, -1] = 1.0
    return control.ss(A, B, C, [[0.0]], dt=ts)


def sampled_delayed_output(
    plant: control.StateSpace, ts: float, tau: float, output: int
) -> control.StateSpace:
    """Map from u_k (zero-order hold over T_s) to ``y(t_k - tau)`` of one plant output.

    Exact for a pure delay tau >= 0 (modified z-transform): with ``tau = n T_s + s``,
    ``x(t_k - tau) = e^{A (T_s - s)} x_{k-n-1} + Gamma(T_s - s) u_{k-n-1}``.
    """
    tau = max(0.0, tau)
    n = math.floor(tau / ts + 1e-12)
    s = tau - n * ts
    Pd = control.sample_system(plant, ts, method="zoh")
    c = plant.C[output : output + 1, :]
    if s <= 1e-12:
        base = control.ss(Pd.A, Pd.B, c, [[0.0]], dt=ts)
        return control.series(base, _delay(n, ts)) if n else base
    nx = plant.nstates
    M = np.zeros((nx + 1, nx + 1))
    M[:nx, :nx] = plant.A
    M[:nx, nx:] = plant.B
    E = expm(M * (ts - s))
    frac = control.ss(Pd.A, Pd.B, c @ E[:nx, :nx], c @ E[:nx, nx:], dt=ts)
    return control.series(frac, _delay(n + 1, ts))


@dataclass(frozen=True)
class EquivalentDelays:
    """Mean measurement delays seen by the MPC (from :attr:`LiftedLoop.records`).

    Attributes
    ----------
    theta : float
        Mean age of theta_hat, s.
    omega : list of (float, float)
        Camera-only: (mean weight 1/s, mean age s) of each sample in omega_hat
        (difference or slope, see :class:`MeasurementRecord`);
        EKF: [(1, mean age of the gyro sample)] (omega read directly).
    """

    theta: float
    omega: list[tuple[float, float]]


def equivalent_delays(lifted: LiftedLoop) -> EquivalentDelays:
    """Average the measurement provenance over the MPC instants of one period."""
    recs = lifted.records
    th = float(np.mean([r.theta_age for r in recs]))
    n_terms = min(len(r.omega_terms) for r in recs)
    om = [
        (
            float(np.mean([r.omega_terms[j][0] for r in recs])),
            float(np.mean([r.omega_terms[j][1] for r in recs])),
        )
        for j in range(n_terms)
    ]
    return EquivalentDelays(theta=th, omega=om)


def loop_transfer(lifted: LiftedLoop) -> control.StateSpace:
    """LTI loop broken at the plant input, at the MPC rate (mean-delay approximation).

    ``L(z) = z^-d K [theta(t_k - a_theta); omega_hat_k; i_k] / u`` with the ZOH plant,
    the d-period computation delay, and the measurement replaced by its mean delays
    (:func:`equivalent_delays`): camera-only omega_hat is the weighted sum of delayed
    theta samples, the EKF's omega_hat the delayed gyro. Negative-feedback convention
    (closed loop ``L / (1 + L)``), ready for :func:`control.margin`.
    """
    case = lifted.case
    fb = lifted.feedback
    ts = fb.ts
    P = linear_plant(case.pitch_model(), fb.theta_op)
    d = equivalent_delays(lifted)
    K = fb.K[0]
    theta_path = sampled_delayed_output(P, ts, d.theta, 0)
    if lifted.case.estimator_name == "ekf":
        omega_path = sampled_delayed_output(P, ts, d.omega[0][1], 1)
    else:
        omega_path = None
        for w, age in d.omega:
            term = w * sampled_delayed_output(P, ts, age, 0)
            omega_path = term if omega_path is None else omega_path + term
    i_path = sampled_delayed_output(P, ts, 0.0, 2)
    meas = float(K[0]) * theta_path + float(K[2]) * i_path
    if omega_path is not None:
        meas = meas + float(K[1]) * omega_path
    n_delay = round(fb.delay / ts)
    L = control.series(meas, _delay(n_delay, ts))
    if fb.K_prev:
        # u_prev = the command computed one period earlier
        L = L + fb.K_prev * _delay(1, ts)
    return control.ss(L, name="loop")


@dataclass(frozen=True)
class LoopMargins:
    """Margins of the LTI loop :func:`loop_transfer` (``control.margin``) and the lifted model.

    Attributes
    ----------
    gain_margin : float
        Gain margin, 1 (inf: none).
    phase_margin_deg : float
        Phase margin, deg.
    w_gain_rad_s, w_phase_rad_s : float
        Phase- and gain-crossover frequencies, rad/s.
    lti_spectral_radius : float
        Spectral radius per T_s of the closed LTI loop ``feedback(L, 1)``.
    lifted_gain_range : tuple of float
        (k_low, k_high) of the exact lifted loop, 1 (nan when not computed).
    """

    gain_margin: float
    phase_margin_deg: float
    w_gain_rad_s: float
    w_phase_rad_s: float
    lti_spectral_radius: float
    lifted_gain_range: tuple[float, float] = (math.nan, math.nan)


def loop_margins(lifted: LiftedLoop, lifted_range: bool = False) -> LoopMargins:
    """:func:`control.margin` of the loop broken at the plant input (and the lifted range)."""
    L = loop_transfer(lifted)
    gm, pm, wcg, wcp = control.margin(L)
    cl = control.feedback(L, 1)
    rho = float(np.max(np.abs(cl.poles())))
    rng = lifted_gain_margin(lifted.case) if lifted_range else (math.nan, math.nan)
    return LoopMargins(
        gain_margin=float(gm),
        phase_margin_deg=float(pm),
        w_gain_rad_s=float(wcg),
        w_phase_rad_s=float(wcp),
        lti_spectral_radius=rho,
        lifted_gain_range=rng,
    )
