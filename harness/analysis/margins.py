"""Margins of the sampled loop: the exact lifted gain range and delay margins, and an LTI loop.

:func:`lifted_gain_margin` bisects a gain on the plant input of the exact lifted model;
:func:`delay_margin` bisects an extra pure delay, at the plant input (the command into
the drivers, exact for any delay inside the lifted model's 1 ms grid: the delayed
command switches inside a step and the drivers' lag is integrated across the switch)
or on the measurement path (added to the camera's and the IMU's latencies, which the
co-simulation delivers at the first communication point at or after them, so the
margin is resolved to the 1 ms step as a run would see it).

:func:`control.margin` needs an LTI loop: :func:`loop_transfer` rebuilds the loop
broken at the controller output at the MPC rate, with the hold and the estimator
replaced by their mean measurement delays (:func:`equivalent_delays`; modified
z-transform, exact for a pure delay), the estimator's low-pass as a continuous
critically damped filter and the disturbance estimate as a first-order filter at the
MPC rate, for the margins and the Bode plot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import control
import numpy as np
from scipy.linalg import expm

from capsule_cosim.components.filters import feedback_filter_system
from capsule_cosim.harness.analysis.lifted_loop import LiftedLoop, lifted_loop
from capsule_cosim.harness.analysis.linearise import linear_plant
from capsule_cosim.harness.analysis.loop_case import LoopCase

DELAY_PATHS = ("input", "measurement")
"""Where :func:`delay_margin` adds the delay: the plant input or the sensors' outputs."""


def _bisect(stable: Callable[[float], bool], lo: float, hi: float, iters: int) -> float:
    """Bisect between ``lo`` (stable) and ``hi`` (unstable); the last stable value."""
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo


def lifted_gain_margin(case: LoopCase, k_max: float = 20.0, iters: int = 12) -> tuple[float, float]:
    """Gain range of the exact lifted loop: the range (k_low, k_high) of a gain k on the
    plant input for which the loop stays stable (k = 1 nominal), by bisection.

    k_low = 0 when the open loop is stable; k_high = inf when stable up to ``k_max``;
    nan bounds when the nominal loop is unstable. Each bound is the last stable gain
    of the bisection (within ``(k_max - 1) / 2^iters`` of the boundary).
    """
    if not lifted_loop(case).stable:
        return math.nan, math.nan

    def stable(k: float) -> bool:
        return lifted_loop(case, input_gain=k).stable

    k_high = math.inf if stable(k_max) else _bisect(stable, 1.0, k_max, iters)
    k_low = 0.0 if stable(1e-6) else _bisect(stable, 1.0, 1e-6, iters)
    return k_low, k_high


def with_measurement_delay(case: LoopCase, delay: float) -> LoopCase:
    """``case`` with ``delay`` (s) added to the camera's and the IMU's latencies."""
    return replace(
        case,
        camera=replace(case.camera, latency_s=case.camera.latency_s + delay),
        imu=replace(case.imu, latency_s=case.imu.latency_s + delay),
    )


def delay_margin(
    case: LoopCase,
    path: str = "input",
    max_delay_s: float = 0.32,
    first_s: float = 0.005,
    tol_s: float = 2.5e-4,
) -> float:
    """Largest extra pure delay (s) that keeps the lifted loop stable.

    Parameters
    ----------
    case : LoopCase
        The loop.
    path : {"input", "measurement"}
        ``input``: on the command into the drivers, unknown to the MPC (its delay
        compensation does not cover it), any real delay. ``measurement``: added to the
        camera's and the IMU's latencies, in whole communication steps.
    max_delay_s : float
        Search limit, s: inf is returned when the loop is still stable there.
    first_s : float
        First trial delay, s; the trial doubles until the loop is unstable, then the
        boundary is bisected (the stable delays are taken to form one interval from 0).
    tol_s : float
        Resolution of the input-delay bisection, s.

    Returns
    -------
    float
        The delay margin, s (nan when the nominal loop is unstable).
    """
    if path not in DELAY_PATHS:
        raise ValueError(f"unknown delay path {path!r}; expected one of {DELAY_PATHS}")
    if not lifted_loop(case).stable:
        return math.nan
    h = case.step

    def stable(tau: float) -> bool:
        if path == "input":
            return lifted_loop(case, input_delay=tau).stable
        return lifted_loop(with_measurement_delay(case, round(tau / h) * h)).stable

    lo, hi = 0.0, first_s if path == "input" else max(h, round(first_s / h) * h)
    while stable(hi):
        if hi >= max_delay_s:
            return math.inf
        lo, hi = hi, min(2.0 * hi, max_delay_s)
    if path == "input":
        iters = max(1, math.ceil(math.log2(max(hi - lo, tol_s) / tol_s)))
        return _bisect(stable, lo, hi, iters)
    k_lo, k_hi = round(lo / h), round(hi / h)  # stable at k_lo steps, unstable at k_hi
    while k_hi - k_lo > 1:
        mid = (k_lo + k_hi) // 2
        if stable(mid * h):
            k_lo = mid
        else:
            k_hi = mid
    return k_lo * h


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


def filtered_plant(
    plant: control.StateSpace, cutoff_hz: float, notch_hz: float = 0.0, notch_damping: float = 0.5
) -> control.StateSpace:
    """The plant with the estimator's filter on theta: outputs [y, y', i].

    The filter is :func:`components.filters.feedback_filter_system` (the notch, if
    any, and the critically damped low-pass in continuous time) driven by theta;
    states [theta, omega, i, y, y'(, q, q')].
    """
    Af, bf = feedback_filter_system(cutoff_hz, notch_hz, notch_damping)
    nf = Af.shape[0]
    A = np.zeros((3 + nf, 3 + nf))
    A[:3, :3] = plant.A
    A[3:, 3:] = Af
    A[3:, 0] = bf
    B = np.zeros((3 + nf, 1))
    B[:3, :] = plant.B
    C = np.zeros((3, 3 + nf))
    C[0, 3] = C[1, 4] = C[2, 2] = 1.0
    return control.ss(A, B, C, np.zeros((3, 1)))


@dataclass(frozen=True)
class EquivalentDelays:
    """Mean measurement delays seen by the MPC (from :attr:`LiftedLoop.records`).

    Attributes
    ----------
    theta : float
        Mean age of theta_hat (with the low-pass: of the filter's input), s.
    omega : list of (float, float)
        Camera-only without the low-pass: (mean weight 1/s, mean age s) of each sample
        in omega_hat; EKF without it: [(1, mean age of the gyro sample)]; with the
        low-pass: [(1, mean age of the filter's input)].
    filtered : bool
        The estimate is the low-pass's output.
    """

    theta: float
    omega: list[tuple[float, float]]
    filtered: bool = False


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
    return EquivalentDelays(theta=th, omega=om, filtered=all(r.filtered for r in recs))


def loop_transfer(lifted: LiftedLoop) -> control.StateSpace:
    """LTI loop broken at the controller output, at the MPC rate (mean-delay approximation).

    ``L(z) = z^-d C(z) [theta_hat_k; omega_hat_k; i_k] / u + K_prev z^-1`` with the ZOH
    plant, the d-period computation delay, the measurement replaced by its mean delays
    (:func:`equivalent_delays`; with the estimator's low-pass, the continuous filter
    :func:`filtered_plant` driven by the delayed pitch) and
    ``C(z) = K + K_d g z / (z - (1 - g)) [-di_eq/dtheta, 0, 1]`` (the disturbance
    estimate). Negative-feedback convention (closed loop ``L / (1 + L)``), ready for
    :func:`control.margin`.
    """
    case = lifted.case
    fb = lifted.feedback
    ts = fb.ts
    P = linear_plant(case.pitch_model(), fb.theta_op)
    d = equivalent_delays(lifted)
    if d.filtered:
        est = case.estimator
        Pf = filtered_plant(P, est.feedback_cutoff_hz, est.notch_hz, est.notch_damping)
        theta_path = sampled_delayed_output(Pf, ts, d.theta, 0)
        omega_path = sampled_delayed_output(Pf, ts, d.theta, 1)
    else:
        theta_path = sampled_delayed_output(P, ts, d.theta, 0)
        if case.estimator_name == "ekf":
            omega_path = sampled_delayed_output(P, ts, d.omega[0][1], 1)
        else:
            omega_path = None
            for w, age in d.omega:
                term = w * sampled_delayed_output(P, ts, age, 0)
                omega_path = term if omega_path is None else omega_path + term
    i_path = sampled_delayed_output(P, ts, 0.0, 2)
    K = fb.K[0]
    meas = float(K[0]) * theta_path + float(K[2]) * i_path
    if omega_path is not None:
        meas = meas + float(K[1]) * omega_path
    if fb.d_gain > 0.0:
        g = fb.d_gain
        est = control.ss(control.tf([g, 0.0], [1.0, -(1.0 - g)], dt=ts))
        meas = meas + fb.K_d * control.series(i_path - fb.i_eq_slope * theta_path, est)
    L = control.series(meas, _delay(round(fb.delay / ts), ts))
    if fb.K_prev:
        # u_prev = the command computed one period earlier
        L = L + fb.K_prev * _delay(1, ts)
    return control.ss(L, name="loop")


@dataclass(frozen=True)
class LoopMargins:
    """Margins of the LTI loop :func:`loop_transfer` (:func:`confirmed_margins`) and the lifted model.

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


CROSSING_TOL = 1e-3
"""Relative tolerance on the state space of a crossing found by
:func:`control.stability_margins` (|L| = 1, or L real and negative), 1."""


def confirmed_margins(L: control.StateSpace) -> tuple[float, float, float, float]:
    """:func:`control.margin` of ``L`` keeping only the crossings its state space confirms.

    ``control.stability_margins`` finds the crossings as roots of polynomials of the
    loop's transfer function; for a discrete loop of some thirty states these include
    frequencies where ``|L|`` is far from 1 (the loop's own response there). Each
    crossing is evaluated on the state space and kept when ``| |L| - 1 |`` (gain
    crossover) or ``|Im L| / |L|`` with ``Re L < 0`` (phase crossover) is within
    :data:`CROSSING_TOL`; of those, the smallest margins in the sense of
    :func:`control.margin`.

    Returns
    -------
    tuple of float
        (gain margin 1, phase margin deg, phase-crossover rad/s, gain-crossover rad/s);
        inf margins and nan frequencies when no crossing is confirmed.
    """
    _, _, _, w_180, w_c, _ = control.stability_margins(L, returnall=True)

    def resp(w: float) -> complex:
        return complex(np.squeeze(L(np.exp(1j * w * L.dt))))

    gains: list[tuple[float, float]] = []  # (gain margin, phase crossover)
    for w in w_180:
        v = resp(float(w))
        if v.real < 0.0 and abs(v.imag) <= CROSSING_TOL * abs(v):
            gains.append((1.0 / abs(v), float(w)))
    phases: list[tuple[float, float]] = []  # (phase margin, gain crossover)
    for w in w_c:
        v = resp(float(w))
        if abs(abs(v) - 1.0) <= CROSSING_TOL:
            phases.append((float(np.remainder(np.angle(v, deg=True), 360.0) - 180.0), float(w)))
    gm, wcg = min(gains, key=lambda g: abs(math.log(g[0])), default=(math.inf, math.nan))
    pm, wcp = min(phases, key=lambda p: abs(p[0]), default=(math.inf, math.nan))
    return gm, pm, wcg, wcp


def loop_margins(lifted: LiftedLoop, lifted_range: bool = False) -> LoopMargins:
    """:func:`confirmed_margins` of the LTI loop (and the lifted gain range)."""
    L = loop_transfer(lifted)
    gm, pm, wcg, wcp = confirmed_margins(L)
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
