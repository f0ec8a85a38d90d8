"""The paper's MPC (III-B) without active constraints, as a linear state feedback.

Near the steady state the controller of :class:`components.controllers.MpcController`
solves, every T_s, the QP of its prediction model linearised at the *reference
equilibrium* ``(theta_r, 0, i_eq(theta_r))``, with the input weight pulling towards the
holding current plus the input-disturbance estimate, ``R (u_j - i_eq(theta_r) - d)^2``,
and the model driven by ``u - d``. Once the governed reference has reached theta_ref it
is constant, so the governor is not part of the linear model; without active
constraints the QP then has the closed-form minimiser
``U* = -H^-1 (Gamma' Qbar (Phi x0 + c - r) - R 1 (u_r + d) - S D' e_0 u_prev)`` and
the command is affine in the estimate, the command in force and d:
``u_0 = u_ff - K x_hat - K_prev u_prev - K_d d`` (:func:`mpc_gain`, analytic;
:func:`mpc_ltv_gain`, the slope of :func:`mpc_unconstrained_input`). Near rest the
estimate d follows ``d <- d + g (i - i_eq(theta_hat) - d)`` with
``g = T_s / disturbance_time_s`` (:class:`MpcFeedback` holds g and the slope of
i_eq). With ``ref_rate = 0`` the controller re-linearises at the measured state; the
same functions then give the slope of that map at its fixed point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from capsule_cosim.components.closed_loop import operating_pattern
from capsule_cosim.components.dynamics import PitchModel, discretize_affine
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.components.qp import condense
from capsule_cosim.components.schedule import controller_model
from capsule_cosim.harness.analysis.linearise import equilibrium


@dataclass(frozen=True)
class CondensedQp:
    """Condensed form of the paper's MPC cost (III-B) for one prediction model.

    ``X = Phi x0 + Gamma U + c`` stacks x_1..x_Np; the cost is
    ``J = (X - r)' Qbar (X - r) + R |U - u_t|^2 + S |D U - e_0 u_prev|^2`` where
    ``(D U - e_0 u_prev)_j = u_j - u_{j-1}`` for j = 0..Np-2 and u_{-1} = u_prev (the
    command in force), and u_t the input target (0 without one), as
    :class:`components.controllers.MpcController` sets it up. The unconstrained
    minimiser is ``U* = -Hinv (Gamma' Qbar (Phi x0 + c - r) - R u_t - S D' e_0 u_prev)``,
    ``Hinv = (Gamma' Qbar Gamma + R I + S D'D)^-1``.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    c: np.ndarray
    Qbar: np.ndarray
    Hinv: np.ndarray
    prev: np.ndarray
    """S D' e_0, shape (Np,): the linear cost coefficient of u_prev."""
    R: float
    """Input weight R, 1/A^2."""

    def first_input(
        self, x0: np.ndarray, theta_ref: float, u_prev: float = 0.0, u_target: float = 0.0
    ) -> float:
        """u_0 of the unconstrained minimiser, A (``u_target``: the input target u_t, A)."""
        N = self.Gamma.shape[1]
        r = np.zeros(3 * N)
        r[0::3] = theta_ref
        g = (
            self.Gamma.T @ self.Qbar @ (self.Phi @ x0 + self.c - r)
            - self.prev * u_prev
            - self.R * u_target
        )
        return float(-(self.Hinv @ g)[0])

    @property
    def gain(self) -> np.ndarray:
        """K, shape (1, 3), with u_0 = u_ff - K x0 - K_prev u_prev (A/rad, A s/rad, 1)."""
        return (self.Hinv @ self.Gamma.T @ self.Qbar @ self.Phi)[:1, :]

    @property
    def gain_prev(self) -> float:
        """K_prev, 1: the slew weight's pull of u_0 towards the command in force (negative)."""
        return float(-(self.Hinv @ self.prev)[0])


def condensed_qp(Ad: np.ndarray, Bd: np.ndarray, dd: np.ndarray, mpc: MpcParams) -> CondensedQp:
    """Condense the MPC's QP for ``x_{j+1} = Ad x_j + Bd u_j + dd`` (paper III-B).

    The weights and horizon are the controller's per step of its period
    (:meth:`MpcParams.per_step`).
    """
    mpc = mpc.per_step()
    N = mpc.N_p
    Phi, Psi, Gamma = condense(Ad, Bd, N)  # the controller's own prediction (components.qp)
    c = Psi @ dd
    Qbar = np.kron(np.eye(N), np.diag([mpc.Q_theta, mpc.Q_omega, 0.0]))
    # slew-weight rows j = 0..Np-2: u_j - u_{j-1}, with u_{-1} = u_prev
    D = np.zeros((max(N - 1, 0), N))
    for j in range(N - 1):
        D[j, j] = 1.0
        if j > 0:
            D[j, j - 1] = -1.0
    e0 = np.zeros(max(N - 1, 0))
    if N > 1:
        e0[0] = 1.0
    Hu = mpc.R * np.eye(N) + mpc.S * D.T @ D
    Hinv = np.linalg.inv(Gamma.T @ Qbar @ Gamma + Hu)
    return CondensedQp(
        Phi=Phi, Gamma=Gamma, c=c, Qbar=Qbar, Hinv=Hinv, prev=mpc.S * D.T @ e0, R=mpc.R
    )


def mpc_period(mpc: MpcParams) -> tuple[float, float]:
    """(T_s, computation delay) of the MPC, s (negative delay_s: one period)."""
    ts = 1.0 / mpc.rate_hz
    return ts, ts if mpc.delay_s < 0 else mpc.delay_s


def hold_current(model: PitchModel, theta: float, u_max: float) -> float:
    """The pattern current holding ``theta`` (rad) statically, within [0, u_max], A.

    As :meth:`components.controllers.MpcController._hold_current` (u_max where the
    pattern has no moment).
    """
    i0 = model.equilibrium_current(float(theta))
    if not math.isfinite(i0):
        return u_max
    return min(max(i0, 0.0), u_max)


def _clip(model: PitchModel, x: np.ndarray) -> np.ndarray:
    tm = model.torque_map
    x = np.asarray(x, dtype=float).copy()
    x[0] = min(max(float(x[0]), tm.theta_min), tm.theta_max)
    return x


def _contact(mpc: MpcParams, model: PitchModel) -> tuple[float, float, float]:
    """The controller's contact rule ``(theta_min, theta_max, tol)``, rad."""
    return (model.torque_map.theta_min, model.torque_map.theta_max, float(mpc.contact_tol))


def mpc_unconstrained_input(
    model: PitchModel,
    x_hat: np.ndarray,
    u_prev: float,
    theta_ref: float,
    mpc: MpcParams,
    d_hat: float = 0.0,
) -> float:
    """u_0 of the MPC's QP without constraints, as :class:`MpcController` sets it up at rest.

    The reference is constant at ``theta_ref`` (the governed ramp has ended). With
    ``ref_rate > 0`` the model is linearised at ``(theta_ref, 0, i_eq(theta_ref))``,
    otherwise at ``(x_hat, u_prev)``; it is driven by ``u - d_hat``; with delay
    compensation x_hat is first predicted over the computation delay with
    ``u_prev - d_hat``; with ``input_target`` R weighs ``u - i_eq(theta_ref) - d_hat``.
    ``d_hat`` (A) is the disturbance estimate after this step's update. Use it to
    cross-check the OSQP answer.
    """
    ts, delay = mpc_period(mpc)
    contact = _contact(mpc, model)
    u_r = hold_current(model, theta_ref, mpc.u_max)
    x0 = _clip(model, x_hat)
    if mpc.ref_rate > 0.0:
        lin: np.ndarray | None = _clip(model, np.array([theta_ref, 0.0, u_r]))
        u_lin = u_r
    else:
        lin, u_lin = None, u_prev
    if mpc.delay_compensation and delay > 0:
        at = x0 if lin is None else lin
        Ad, Bd, dd = discretize_affine(at, u_lin, delay, model, contact)
        x0 = Ad @ x0 + Bd[:, 0] * (u_prev - d_hat) + dd
    x0 = _clip(model, x0)
    at = x0 if lin is None else lin
    Ad, Bd, dd = discretize_affine(at, u_lin, ts, model, contact)
    dd = dd - Bd[:, 0] * d_hat
    target = u_r + d_hat if mpc.input_target else 0.0
    return condensed_qp(Ad, Bd, dd, mpc).first_input(x0, theta_ref, u_prev, target)


@dataclass(frozen=True)
class MpcFeedback:
    """The unconstrained MPC linearised at its steady state: ``u = u_ff - K x - K_prev u_prev - K_d d``.

    Attributes
    ----------
    K : ndarray, shape (1, 3)
        Gain on x_hat = [theta_hat, omega_hat, i] (A/rad, A s/rad, 1).
    K_prev : float
        Gain on u_prev, the command in force, 1.
    K_d : float
        Gain on the input-disturbance estimate d, 1.
    ts : float
        T_s, s.
    delay : float
        Computation delay, s.
    theta_op : float
        Pitch of the steady state theta*, rad (theta_ref when the loop is offset-free).
    u_op : float
        Plant current holding theta*, A.
    d_op : float
        Disturbance estimate at the steady state d*, A.
    d_gain : float
        Gain g of the disturbance update near rest, ``min(T_s / disturbance_time_s, 1)``
        (0: no estimate), 1.
    i_eq_slope : float
        d i_eq / d theta of the controller's model at theta*, A/rad.
    K_lti : ndarray, shape (1, 4)
        [K, K_d] of the analytic condensed QP at the reference equilibrium
        (:func:`mpc_gain`), for comparison.
    """

    K: np.ndarray
    K_prev: float
    K_d: float
    ts: float
    delay: float
    theta_op: float
    u_op: float
    d_op: float
    d_gain: float
    i_eq_slope: float
    K_lti: np.ndarray


def _controller_pitch_model(mpc: MpcParams, theta_ref: float) -> PitchModel:
    """The controller's model with the pattern it holds ``theta_ref`` (rad) with."""
    return controller_model(mpc, operating_pattern(mpc, theta_ref), mpc.tau_c)


def _steady_disturbance(mpc: MpcParams, model: PitchModel, theta: float, current: float) -> float:
    """Fixed point of the disturbance update at rest: ``current - i_eq(theta)`` (0 without)."""
    if mpc.disturbance_time_s <= 0.0:
        return 0.0
    return min(max(current - hold_current(model, theta, mpc.u_max), -mpc.u_max), mpc.u_max)


def mpc_fixed_point(
    mpc: MpcParams,
    theta_ref: float,
    model: PitchModel | None = None,
    plant: PitchModel | None = None,
) -> float:
    """Pitch theta* (rad) at which the unconstrained MPC holds the plant in equilibrium.

    theta* solves ``u_mpc([theta*, 0, i0], u_prev = i0, d*) = i0`` with i0 the plant's
    static-balance current and d* = i0 - i_eq(theta*) the disturbance estimate's fixed
    point (0 without it). With the input target and the disturbance estimate the loop
    is offset-free (theta* = theta_ref) even when the controller's model differs from
    the plant; without them the ``R u^2`` term leaves an offset.

    Raises
    ------
    ValueError
        No theta* within 5 deg of ``theta_ref`` (the offset is larger, or the
        unconstrained MPC holds the plant nowhere near it): there is no steady state
        to linearise at.
    """
    model = model or _controller_pitch_model(mpc, theta_ref)
    plant = plant or model

    def g(th: float) -> float:
        x, i0 = equilibrium(plant, th)
        d = _steady_disturbance(mpc, model, th, i0)
        return mpc_unconstrained_input(model, x, i0, theta_ref, mpc, d) - i0

    if abs(g(theta_ref)) <= 1e-12:
        return theta_ref
    tm = model.torque_map
    span = math.radians(5.0)
    lo, hi = max(theta_ref - span, tm.theta_min), min(theta_ref + span, tm.theta_max)
    g_lo, g_hi = g(lo), g(hi)
    if not g_lo * g_hi <= 0.0:  # no sign change (or NaN): brentq has no bracket
        raise ValueError(
            f"mpc_fixed_point: the unconstrained MPC holds the plant at no pitch within "
            f"{math.degrees(span):g} deg of theta_ref = {math.degrees(theta_ref):.4g} deg "
            f"(u_mpc - i0 = {g_lo:.3g} A and {g_hi:.3g} A at the ends): no steady state "
            "to linearise at"
        )
    return float(brentq(g, lo, hi, xtol=1e-12))


def mpc_ltv_gain(
    mpc: MpcParams,
    x_hat: np.ndarray,
    u_prev: float,
    theta_ref: float,
    d_hat: float = 0.0,
    model: PitchModel | None = None,
    eps: float = 1e-6,
) -> tuple[np.ndarray, float, float]:
    """Slope of :func:`mpc_unconstrained_input` at (x_hat, u_prev, d_hat) (central differences).

    Returns ``(K (1, 3), K_prev, K_d)`` with ``du_0 = -K dx_hat - K_prev du_prev - K_d dd``.
    Linearised at the reference equilibrium the map is affine and this equals
    :func:`mpc_gain`; re-linearising at the measured state (``ref_rate = 0``) it differs
    from it by the model's curvature times the offset of the expansion point.
    """
    model = model or _controller_pitch_model(mpc, theta_ref)
    x_hat = np.asarray(x_hat, dtype=float)

    def u0(x: np.ndarray, up: float, d: float) -> float:
        return mpc_unconstrained_input(model, x, up, theta_ref, mpc, d)

    K = np.zeros((1, 3))
    for k in range(3):
        dx = np.zeros(3)
        dx[k] = eps
        K[0, k] = -(u0(x_hat + dx, u_prev, d_hat) - u0(x_hat - dx, u_prev, d_hat)) / (2 * eps)
    K_prev = -(u0(x_hat, u_prev + eps, d_hat) - u0(x_hat, u_prev - eps, d_hat)) / (2 * eps)
    K_d = -(u0(x_hat, u_prev, d_hat + eps) - u0(x_hat, u_prev, d_hat - eps)) / (2 * eps)
    return K, K_prev, K_d


def mpc_gain(mpc: MpcParams, theta_ref: float, model: PitchModel | None = None) -> np.ndarray:
    """Analytic ``[K, K_d]`` (shape (1, 4)) of the unconstrained MPC at the reference equilibrium.

    The prediction model is the controller's own (:func:`controller_model`: its alpha,
    c_theta, tau_c, table and pattern) linearised at ``(theta_ref, 0, i_eq(theta_ref))``
    (the model the controller uses with ``ref_rate > 0``). With ``F = -e_0' Hinv`` and
    ``W = Gamma' Qbar``: ``-K = F W Phi A_e``, ``-K_d = -F W Phi B_e - F W Gamma 1 - R F 1``
    (the last term with the input target), where (A_e, B_e) predict over the
    computation delay (identity and 0 without delay compensation).
    """
    mpc = mpc.per_step()
    model = model or _controller_pitch_model(mpc, theta_ref)
    ts, delay = mpc_period(mpc)
    u_r = hold_current(model, theta_ref, mpc.u_max)
    x0 = np.array([theta_ref, 0.0, u_r])
    Ad, Bd, dd = discretize_affine(x0, u_r, ts, model)
    qp = condensed_qp(Ad, Bd, dd, mpc)
    F = -qp.Hinv[0, :]
    W = qp.Gamma.T @ qp.Qbar
    gx = F @ W @ qp.Phi
    Ae, Be = np.eye(3), np.zeros(3)
    if mpc.delay_compensation and delay > 0:
        Ae, Be2, _ = discretize_affine(x0, u_r, delay, model)
        Be = Be2[:, 0]
    ones = np.ones(mpc.N_p)
    dud = -gx @ Be - F @ W @ qp.Gamma @ ones - (mpc.R * F @ ones if mpc.input_target else 0.0)
    return np.concatenate([-(gx @ Ae), [-dud]]).reshape(1, 4)


_FEEDBACK_CACHE: dict[tuple[object, ...], MpcFeedback] = {}


def mpc_feedback(mpc: MpcParams, theta_ref: float, plant: PitchModel | None = None) -> MpcFeedback:
    """First-order model of the MPC as it runs, at its steady state.

    theta* = :func:`mpc_fixed_point`, d* its disturbance estimate; K, K_prev, K_d =
    :func:`mpc_ltv_gain` there; K_lti = :func:`mpc_gain` for reference; the
    disturbance update's gain g and the slope of i_eq at theta*. Results are cached
    per (mpc, theta_ref, plant numbers).
    """
    key: tuple[object, ...] = (mpc, theta_ref)
    if plant is not None:
        key += (
            plant.I_p,
            plant.mgL,
            plant.alpha,
            plant.c_theta,
            plant.pattern,
            plant.tau_c,
            plant.torque_map.table.tau.tobytes(),
            plant.torque_map.table.theta_rad.tobytes(),
        )
    try:
        return _FEEDBACK_CACHE[key]
    except TypeError:
        return _mpc_feedback(mpc, theta_ref, plant)
    except KeyError:
        fb = _FEEDBACK_CACHE[key] = _mpc_feedback(mpc, theta_ref, plant)
        return fb


def _mpc_feedback(mpc: MpcParams, theta_ref: float, plant: PitchModel | None) -> MpcFeedback:
    model = _controller_pitch_model(mpc, theta_ref)
    ts, delay = mpc_period(mpc)
    th = mpc_fixed_point(mpc, theta_ref, model, plant)
    x, u = equilibrium(plant or model, th)
    d = _steady_disturbance(mpc, model, th, u)
    K, K_prev, K_d = mpc_ltv_gain(mpc, x, u, theta_ref, d, model)
    eps = 1e-6
    slope = (
        hold_current(model, th + eps, mpc.u_max) - hold_current(model, th - eps, mpc.u_max)
    ) / (2 * eps)
    gain = min(ts / mpc.disturbance_time_s, 1.0) if mpc.disturbance_time_s > 0.0 else 0.0
    return MpcFeedback(
        K=K,
        K_prev=K_prev,
        K_d=K_d,
        ts=ts,
        delay=delay,
        theta_op=th,
        u_op=u,
        d_op=d,
        d_gain=gain,
        i_eq_slope=slope,
        K_lti=mpc_gain(mpc, theta_ref, model),
    )
