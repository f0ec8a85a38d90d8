"""The paper's MPC (III-B) without active constraints, as a linear state feedback.

With no active constraint, the condensed QP has the closed-form minimiser
``U* = -H^-1 (Gamma' Qbar (Phi x0 + c) - Gamma' r)``, so ``u_0 = u_ff - K x0``
(:class:`CondensedQp`, :func:`mpc_gain`). The controller re-linearises its prediction
model at every step, which changes the model only to second order in the deviation;
its steady state sits slightly off theta_ref (the ``R u^2`` term), so the first-order
model of the MPC as it runs is the slope of the re-linearising map at its fixed point
theta* (:func:`mpc_feedback`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import brentq

from capsule_cosim.components.controllers import controller_model
from capsule_cosim.components.dynamics import PitchModel, discretize_affine
from capsule_cosim.components.parameters import PATTERNS, MpcParams
from capsule_cosim.harness.analysis.linearise import equilibrium, pattern_mode


@dataclass(frozen=True)
class CondensedQp:
    """Condensed form of the paper's MPC cost (III-B) for one prediction model.

    ``X = Phi x0 + Gamma U + c`` stacks x_1..x_Np; the cost is
    ``J = (X - r)' Qbar (X - r) + R |U|^2 + S |D U - e_0 u_prev|^2`` where
    ``(D U - e_0 u_prev)_j = u_j - u_{j-1}`` for j = 0..Np-2 and u_{-1} = u_prev (the
    command in force), as :class:`components.controllers.MpcController` sets it up.
    The unconstrained minimiser is
    ``U* = -Hinv (Gamma' Qbar (Phi x0 + c - r) - S D' e_0 u_prev)``,
    ``Hinv = (Gamma' Qbar Gamma + R I + S D'D)^-1``.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    c: np.ndarray
    Qbar: np.ndarray
    Hinv: np.ndarray
    prev: np.ndarray
    """S D' e_0, shape (Np,): the linear cost coefficient of u_prev."""

    def first_input(self, x0: np.ndarray, theta_ref: float, u_prev: float = 0.0) -> float:
        """u_0 of the unconstrained minimiser, A."""
        N = self.Gamma.shape[1]
        r = np.zeros(3 * N)
        r[0::3] = theta_ref
        g = self.Gamma.T @ self.Qbar @ (self.Phi @ x0 + self.c - r) - self.prev * u_prev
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
    """Condense the MPC's QP for ``x_{j+1} = Ad x_j + Bd u_j + dd`` (paper III-B)."""
    N = mpc.N_p
    Phi = np.zeros((3 * N, 3))
    Gamma = np.zeros((3 * N, N))
    c = np.zeros(3 * N)
    AB = [Bd[:, 0]]  # A^m B, m = 0..N-1
    for _ in range(N - 1):
        AB.append(Ad @ AB[-1])
    Ak = np.eye(3)
    ck = np.zeros(3)
    for j in range(N):
        # x_{j+1} = A^{j+1} x0 + sum_col A^{j-col} B u_col + c_{j+1}
        for col in range(j + 1):
            Gamma[3 * j : 3 * j + 3, col] = AB[j - col]
        Ak = Ad @ Ak
        ck = Ad @ ck + dd
        Phi[3 * j : 3 * j + 3] = Ak
        c[3 * j : 3 * j + 3] = ck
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
    return CondensedQp(Phi=Phi, Gamma=Gamma, c=c, Qbar=Qbar, Hinv=Hinv, prev=mpc.S * D.T @ e0)


def mpc_period(mpc: MpcParams) -> tuple[float, float]:
    """(T_s, computation delay) of the MPC, s (negative delay_s: one period)."""
    ts = 1.0 / mpc.rate_hz
    return ts, ts if mpc.delay_s < 0 else mpc.delay_s


def mpc_unconstrained_input(
    model: PitchModel, x_hat: np.ndarray, u_prev: float, theta_ref: float, mpc: MpcParams
) -> float:
    """u_0 of the MPC's QP without constraints, exactly as :class:`MpcController` sets it up.

    The model is re-linearised at (x_hat, u_prev) and, with delay compensation, x_hat is
    first predicted over the computation delay. Use it to cross-check the OSQP answer.
    """
    ts, delay = mpc_period(mpc)
    tm = model.torque_map
    x0 = np.asarray(x_hat, dtype=float).copy()
    x0[0] = min(max(x0[0], tm.theta_min), tm.theta_max)  # as the controller does
    contact = _contact(mpc, model)
    if mpc.delay_compensation and delay > 0:
        Ad, Bd, dd = discretize_affine(x0, u_prev, delay, model, contact)
        x0 = Ad @ x0 + Bd[:, 0] * u_prev + dd
    Ad, Bd, dd = discretize_affine(x0, u_prev, ts, model, contact)
    return condensed_qp(Ad, Bd, dd, mpc).first_input(x0, theta_ref, u_prev)


def _contact(mpc: MpcParams, model: PitchModel) -> tuple[float, float, float]:
    """The controller's contact rule ``(theta_min, theta_max, tol)``, rad."""
    return (model.torque_map.theta_min, model.torque_map.theta_max, float(mpc.contact_tol))


@dataclass(frozen=True)
class MpcFeedback:
    """The unconstrained MPC linearised at an equilibrium: ``u = u_ff - K x0``.

    Attributes
    ----------
    K : ndarray, shape (1, 3)
        Gain on x0 = [theta, omega, i] (A/rad, A s/rad, 1).
    K_prev : float
        Gain on u_prev (nonzero only with delay compensation), 1.
    ts : float
        T_s, s.
    delay : float
        Computation delay, s.
    theta_op : float
        Pitch of the linearisation, rad (theta_ref, or the MPC's fixed point theta*).
    K_lti : ndarray, shape (1, 3)
        The condensed-QP gain of the LTI model at the equilibrium of theta_ref.
    """

    K: np.ndarray
    K_prev: float
    ts: float
    delay: float
    theta_op: float
    K_lti: np.ndarray


def _controller_pitch_model(mpc: MpcParams) -> PitchModel:
    pattern = PATTERNS[pattern_mode(mpc.pattern)]
    return controller_model(mpc, pattern, mpc.tau_c)


def mpc_fixed_point(
    mpc: MpcParams,
    theta_ref: float,
    model: PitchModel | None = None,
    plant: PitchModel | None = None,
) -> float:
    """Pitch theta* (rad) at which the unconstrained MPC holds the plant in equilibrium.

    The input weight R u^2 penalises the holding current, so the MPC settles slightly
    off theta_ref: theta* solves ``u_mpc([theta*, 0, i0(theta*)], u_prev = i0) = i0(theta*)``
    with i0 the plant's static-balance current.
    """
    model = model or _controller_pitch_model(mpc)
    plant = plant or model

    def g(th: float) -> float:
        x, i0 = equilibrium(plant, th)
        return mpc_unconstrained_input(model, x, i0, theta_ref, mpc) - i0

    span = math.radians(5.0)
    try:
        return float(brentq(g, theta_ref - span, theta_ref + span, xtol=1e-12))
    except ValueError:
        return theta_ref


def mpc_ltv_gain(
    mpc: MpcParams,
    x_hat: np.ndarray,
    u_prev: float,
    theta_ref: float,
    model: PitchModel | None = None,
    eps: float = 1e-6,
) -> tuple[np.ndarray, float]:
    """Jacobian of the re-linearising MPC's u_0 w.r.t. (x_hat, u_prev) (central differences).

    Returns (-du0/dx_hat (1, 3), -du0/du_prev), i.e. ``du_0 = -K dx_hat - K_prev du_prev``.
    Differs from :attr:`CondensedQp.gain` by the curvature of the model times the
    offset between the expansion point and the MPC's own steady state (first order).
    """
    model = model or _controller_pitch_model(mpc)
    K = np.zeros((1, 3))
    x_hat = np.asarray(x_hat, dtype=float)
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        up = mpc_unconstrained_input(model, x_hat + d, u_prev, theta_ref, mpc)
        dn = mpc_unconstrained_input(model, x_hat - d, u_prev, theta_ref, mpc)
        K[0, k] = -(up - dn) / (2 * eps)
    up = mpc_unconstrained_input(model, x_hat, u_prev + eps, theta_ref, mpc)
    dn = mpc_unconstrained_input(model, x_hat, u_prev - eps, theta_ref, mpc)
    return K, -(up - dn) / (2 * eps)


def mpc_gain(mpc: MpcParams, theta0: float, model: PitchModel | None = None) -> MpcFeedback:
    """Linear state feedback of the unconstrained MPC at the equilibrium of theta0.

    The prediction model is the controller's own (:func:`controller_model`: its
    alpha, c_theta, tau_c, table and pattern). With delay compensation the
    measured state is predicted over the delay with u_prev, so
    ``u = u_ff - K (Ad_d x_hat + Bd_d u_prev)``.
    """
    model = model or _controller_pitch_model(mpc)
    ts, delay = mpc_period(mpc)
    x0, u0 = equilibrium(model, theta0)
    Ad, Bd, dd = discretize_affine(x0, u0, ts, model)
    qp = condensed_qp(Ad, Bd, dd, mpc)
    K = qp.gain
    K_prev = qp.gain_prev
    if mpc.delay_compensation and delay > 0:
        Ae, Be, _ = discretize_affine(x0, u0, delay, model)
        K_prev += float((K @ Be)[0, 0])
        K = K @ Ae
    return MpcFeedback(K=K, K_prev=K_prev, ts=ts, delay=delay, theta_op=theta0, K_lti=K)


_FEEDBACK_CACHE: dict[tuple[object, ...], MpcFeedback] = {}


def mpc_feedback(mpc: MpcParams, theta_ref: float, plant: PitchModel | None = None) -> MpcFeedback:
    """First-order model of the MPC as it runs: at its fixed point, re-linearising.

    theta_op = :func:`mpc_fixed_point`; K, K_prev = :func:`mpc_ltv_gain` there;
    K_lti = :func:`mpc_gain` (the textbook LTI gain at theta_ref) for reference.
    Results are cached per (mpc, theta_ref, plant numbers).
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
    model = _controller_pitch_model(mpc)
    lti = mpc_gain(mpc, theta_ref, model)
    th = mpc_fixed_point(mpc, theta_ref, model, plant)
    x, u = equilibrium(plant or model, th)
    K, K_prev = mpc_ltv_gain(mpc, x, u, theta_ref, model)
    return replace(lti, K=K, K_prev=K_prev, theta_op=th, K_lti=lti.K)
