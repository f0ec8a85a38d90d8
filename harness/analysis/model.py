"""Linear analysis of the capsule pitch loop with python-control (issue 7; paper III-V).

Three layers, all built from the one dynamics model :mod:`components.dynamics`:

1. **Operating points** (:func:`operating_point`): for a pitch theta0 and an
   excitation mode, the static-balance current i0 (``alpha i0 tau_p(theta0) =
   m g L cos(theta0)``), the continuous linearisation ``x' = A x + B u`` of
   :func:`components.dynamics.actuated_rhs` (x = [theta, omega, i], u = u_cmd) as a
   :class:`control.StateSpace`, cross-checked against :func:`control.linearize` of a
   :func:`control.nlsys` built on the same right-hand side, its poles, natural
   frequency and damping ratio (or growth rate), controllability and observability.
2. **The unconstrained MPC as a state feedback** (:func:`mpc_gain`): with no active
   constraint, the paper's QP (III-B) has the closed-form minimiser
   ``U* = -H^-1 (Gamma' Qbar (Phi x0 + c) - Gamma' r)``, so ``u_0 = u_ff - K x0``.
   The re-linearisation at every step changes the model only to second order in the
   deviation, so near an equilibrium the LTV MPC acts as this LTI gain.
3. **The sampled closed loop** (:func:`lifted_loop`): an exact linear *periodic* model
   of the simulated loop of :func:`components.closed_loop.run_closed_loop`, on the
   same 1 ms communication grid, in the same Gauss-Seidel order and with the same
   sample clocks: zero-order hold on the command, the computation delay, the camera's
   frame acquisition, sample-and-hold and latency, the IMU's BLE latency (its samples
   in flight are slots of the lifted state), the 50 Hz polling and
   velocity of the camera-only estimator (held-value difference over
   ``velocity_window_s``, or the least-squares slope over frames when it is 0, with
   the held history in the lifted state), and the EKF with its
   periodic (not merely steady-state) Kalman gains. Its monodromy matrix over the
   least common period is a discrete-time :class:`control.StateSpace`; the loop is
   stable iff its spectral radius is below one. An LTI approximation at the MPC rate
   (:func:`loop_transfer`; hold and estimator replaced by their mean delays) gives the
   loop broken at the plant input for :func:`control.margin` and the Bode plot.

Everything is returned as data (dataclasses and plain ``dict`` rows).
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from fractions import Fraction
from typing import Any

import control
import numpy as np
from capsule_cosim.components.base import SampleClock, deliver
from capsule_cosim.components.controllers import controller_model
from capsule_cosim.components.dynamics import (
    PitchModel,
    actuated_jacobian,
    actuated_rhs,
    discretize_affine,
)
from capsule_cosim.components.parameters import (
    PATTERNS,
    CameraOnlyParams,
    CameraParams,
    DriverParams,
    EkfParams,
    G,
    ImuParams,
    MpcParams,
    PlantParams,
)
from scipy.linalg import expm

MODES = ("diagonal", "vertical")
"""Excitation modes (paper II-D): diagonal pair (coils 1, 3) and vertical (all four)."""
I_MAX_A = 1.0
"""Current limit per coil, A (paper II-B); |i0| above it is flagged."""
COMM_STEP_S = 1e-3
"""Communication step of :func:`components.closed_loop.run_closed_loop`, s."""
ESTIMATORS = ("camera_only", "ekf")

# --------------------------------------------------------------------------------------
# 1. Operating points
# --------------------------------------------------------------------------------------


def plant_model(
    mode: str = "diagonal",
    plant: PlantParams | None = None,
    driver: DriverParams | None = None,
) -> PitchModel:
    """The plant's :class:`PitchModel` for an excitation mode.

    Parameters
    ----------
    mode : {"diagonal", "vertical"}
        Excitation pattern p (paper II-D).
    plant : PlantParams, optional
        Plant parameters (default values if omitted).
    driver : DriverParams, optional
        Driver parameters; tau_c (s) is taken from them.
    """
    if mode not in PATTERNS:
        raise ValueError(f"unknown mode {mode!r}; expected one of {tuple(PATTERNS)}")
    plant = plant or PlantParams()
    driver = driver or DriverParams()
    p = PATTERNS[mode]
    return PitchModel.from_params(plant, pattern=(p[0], p[1], p[2], p[3]), tau_c=driver.tau_c)


def nonlinear_system(model: PitchModel) -> control.NonlinearIOSystem:
    """:func:`control.nlsys` of :func:`actuated_rhs` (states theta, omega, i; input u_cmd)."""

    def updfcn(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        return actuated_rhs(t, x, u, model)

    return control.nlsys(
        updfcn,
        None,
        inputs=["u_cmd"],
        outputs=["theta", "omega", "i"],
        states=["theta", "omega", "i"],
        name="pitch",
    )


def equilibrium(model: PitchModel, theta0: float) -> tuple[np.ndarray, float]:
    """Equilibrium state x0 = [theta0, 0, i0] (rad, rad/s, A) and input u0 = i0 (A)."""
    i0 = model.equilibrium_current(theta0)
    return np.array([theta0, 0.0, i0]), i0


def linear_plant(model: PitchModel, theta0: float) -> control.StateSpace:
    """Continuous linearisation at the equilibrium of theta0, outputs the full state."""
    x0, _ = equilibrium(model, theta0)
    A, B = actuated_jacobian(x0, model)
    return control.ss(
        A,
        B,
        np.eye(3),
        np.zeros((3, 1)),
        inputs=["u_cmd"],
        outputs=["theta", "omega", "i"],
        states=["theta", "omega", "i"],
        name="pitch_lin",
    )


@dataclass(frozen=True)
class OperatingPoint:
    """Linear analysis of one equilibrium (theta0, mode).

    Attributes
    ----------
    theta0 : float
        Pitch theta0, rad.
    mode : str
        Excitation mode.
    i0 : float
        Static-balance pattern current i0, A (inf when the pattern has no moment).
    within_limit : bool
        |i0| <= 1 A (paper II-B).
    sys : control.StateSpace
        Continuous linearisation (A, B, C = I, D = 0), states theta, omega, i.
    jacobian_error : float
        Relative distance max|A - A_lin|/max|A| + max|B - B_lin|/max|B| to
        :func:`control.linearize` (forward differences; larger at the table's ends).
    poles : ndarray of complex, shape (3,)
        Open-loop poles, 1/s, sorted by decreasing real part.
    wn : float
        Natural frequency of the pitch pair, rad/s (nan when the pair is real).
    zeta : float
        Damping ratio of the pitch pair, 1 (nan when the pair is real).
    growth_rate : float
        Largest real part of the poles, 1/s (> 0: unstable, e-folding rate).
    controllable : bool
        rank ctrb(A, B) = 3.
    observable_theta : bool
        rank obsv(A, [1 0 0]) = 3.
    observable_theta_omega : bool
        rank obsv(A, [[1 0 0], [0 1 0]]) = 3.
    """

    theta0: float
    mode: str
    i0: float
    within_limit: bool
    sys: control.StateSpace
    jacobian_error: float
    poles: np.ndarray
    wn: float
    zeta: float
    growth_rate: float
    controllable: bool
    observable_theta: bool
    observable_theta_omega: bool

    def row(self) -> dict[str, float | str | bool]:
        """One row of ``operating_points.csv``."""
        out: dict[str, float | str | bool] = {
            "theta0_deg": round(math.degrees(self.theta0), 6),
            "mode": self.mode,
            "i0_a": self.i0,
            "i0_within_1a": self.within_limit,
        }
        for k, p in enumerate(self.poles, start=1):
            out[f"pole{k}_re"] = float(p.real)
            out[f"pole{k}_im"] = float(p.imag)
        out.update(
            wn_rad_s=self.wn,
            zeta=self.zeta,
            growth_rate_1_s=self.growth_rate,
            controllable=self.controllable,
            observable_theta=self.observable_theta,
            observable_theta_omega=self.observable_theta_omega,
            jacobian_error=self.jacobian_error,
        )
        return out


def _rank_full(M: np.ndarray) -> bool:
    s = np.linalg.svd(M, compute_uv=False)
    return bool(s[-1] > 1e-9 * s[0])


def operating_point(
    theta0: float, mode: str = "diagonal", model: PitchModel | None = None
) -> OperatingPoint:
    """Linear analysis at the equilibrium of pitch ``theta0`` (rad) in ``mode``."""
    model = model or plant_model(mode)
    x0, u0 = equilibrium(model, theta0)
    if not math.isfinite(u0):
        raise ValueError(
            f"no equilibrium at {math.degrees(theta0):.2f} deg: the pattern has no moment"
        )
    sys = linear_plant(model, theta0)
    with warnings.catch_warnings():  # control.linearize steps past the table's ends at 0 and 90 deg
        warnings.simplefilter("ignore", RuntimeWarning)
        lin = control.linearize(nonlinear_system(model), x0, [u0])
    err = float(
        np.max(np.abs(sys.A - lin.A)) / np.max(np.abs(sys.A))
        + np.max(np.abs(sys.B - lin.B)) / np.max(np.abs(sys.B))
    )
    poles = np.asarray(sys.poles(), dtype=complex)
    poles = poles[np.argsort(-poles.real, kind="stable")]
    # The pitch pair is the spectrum of the mechanical 2x2 block (A is block triangular;
    # the third pole is the driver's -1/tau_c).
    pair = np.linalg.eigvals(sys.A[:2, :2])
    if abs(pair[0].imag) > 0.0:
        wn = float(abs(pair[0]))
        zeta = float(-pair[0].real / wn)
    else:
        wn = zeta = math.nan
    return OperatingPoint(
        theta0=theta0,
        mode=mode,
        i0=u0,
        within_limit=abs(u0) <= I_MAX_A,
        sys=sys,
        jacobian_error=err,
        poles=poles,
        wn=wn,
        zeta=zeta,
        growth_rate=float(np.max(poles.real)),
        controllable=_rank_full(control.ctrb(sys.A, sys.B)),
        observable_theta=_rank_full(control.obsv(sys.A, sys.C[:1, :])),
        observable_theta_omega=_rank_full(control.obsv(sys.A, sys.C[:2, :])),
    )


def operating_points(
    thetas: Iterable[float] | None = None,
    modes: Sequence[str] = MODES,
    plant: PlantParams | None = None,
    driver: DriverParams | None = None,
) -> list[OperatingPoint]:
    """:func:`operating_point` over ``thetas`` (rad; default: the table's grid) and modes."""
    out: list[OperatingPoint] = []
    for mode in modes:
        model = plant_model(mode, plant, driver)
        grid = model.torque_map.table.theta_rad if thetas is None else thetas
        for th in grid:
            th = float(th)
            if math.isfinite(model.equilibrium_current(th)):
                out.append(operating_point(th, mode, model))
    return out


def finite_difference_jacobian(
    model: PitchModel, x: np.ndarray, u: float, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobians (A, B) of :func:`actuated_rhs` at (x, u)."""
    A = np.zeros((3, 3))
    for k in range(3):
        dx = np.zeros(3)
        dx[k] = eps
        A[:, k] = (
            actuated_rhs(0.0, x + dx, np.array([u]), model)
            - actuated_rhs(0.0, x - dx, np.array([u]), model)
        ) / (2 * eps)
    B = (
        actuated_rhs(0.0, x, np.array([u + eps]), model)
        - actuated_rhs(0.0, x, np.array([u - eps]), model)
    ).reshape(3, 1) / (2 * eps)
    return A, B


# --------------------------------------------------------------------------------------
# 2. The unconstrained MPC
# --------------------------------------------------------------------------------------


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
        Ad, Bd, dd = _discretize(x0, u_prev, delay, model, contact)
        x0 = Ad @ x0 + Bd[:, 0] * u_prev + dd
    Ad, Bd, dd = _discretize(x0, u_prev, ts, model, contact)
    return condensed_qp(Ad, Bd, dd, mpc).first_input(x0, theta_ref, u_prev)


def _contact(mpc: MpcParams, model: PitchModel) -> tuple[float, float, float] | None:
    tol = getattr(mpc, "contact_tol", None)
    if tol is None:
        return None
    return (model.torque_map.theta_min, model.torque_map.theta_max, float(tol))


def _discretize(
    x0: np.ndarray,
    u0: float,
    ts: float,
    model: PitchModel,
    contact: tuple[float, float, float] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`discretize_affine`, with the contact rule when this version supports it."""
    if contact is None:
        return discretize_affine(x0, u0, ts, model)
    return discretize_affine(x0, u0, ts, model, contact)  # type: ignore[call-arg]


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
    pattern = PATTERNS["diagonal" if mpc.pattern == 0 else "vertical"]
    return controller_model(mpc, pattern)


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
    from scipy.optimize import brentq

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


# --------------------------------------------------------------------------------------
# 3. The sampled closed loop: exact lifted periodic model
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopCase:
    """One closed loop to analyse (parameters of every block, as in ``LoopConfig``).

    Attributes
    ----------
    mpc : MpcParams
        Controller (rate_hz = 1/T_s, delay, weights).
    camera : CameraParams
        Camera (frame_rate_hz, hold_rate_hz, latency_s).
    estimator : CameraOnlyParams or EkfParams
        Estimator; its type selects camera-only or EKF.
    imu : ImuParams
        IMU (rate_hz).
    plant : PlantParams
        Plant.
    driver : DriverParams
        Driver (tau_c).
    theta_ref : float
        Reference and linearisation pitch theta_ref, rad.
    step : float
        Communication step of the simulation being modelled, s.
    """

    mpc: MpcParams = field(default_factory=MpcParams)
    camera: CameraParams = field(default_factory=CameraParams)
    estimator: CameraOnlyParams | EkfParams = field(default_factory=CameraOnlyParams)
    imu: ImuParams = field(default_factory=ImuParams)
    plant: PlantParams = field(default_factory=PlantParams)
    driver: DriverParams = field(default_factory=DriverParams)
    theta_ref: float = math.radians(30.0)
    step: float = COMM_STEP_S

    @property
    def estimator_name(self) -> str:
        """ "ekf" or "camera_only"."""
        return "ekf" if isinstance(self.estimator, EkfParams) else "camera_only"

    @classmethod
    def from_loop_config(cls, cfg: Any, step: float = COMM_STEP_S) -> LoopCase:
        """From a :class:`components.closed_loop.LoopConfig` (MPC strategies only)."""
        if not isinstance(cfg.controller, MpcParams):
            raise ValueError("linear loop analysis needs the MPC controller")
        return cls(
            mpc=cfg.controller,
            camera=cfg.camera,
            estimator=cfg.estimator,
            imu=cfg.imu,
            plant=cfg.plant,
            driver=cfg.driver,
            theta_ref=cfg.theta_ref,
            step=step,
        )


def paper_case(strategy: str, **overrides: Any) -> LoopCase:
    """The paper's case (``mpc_cam30``, ``mpc_cam5``, ``mpc_ekf_cam1``) with defaults."""
    from capsule_cosim.components.closed_loop import paper_config

    return replace(LoopCase.from_loop_config(paper_config(strategy, "0to30")), **overrides)


def _lcm_period(rates: Iterable[float], step: float) -> float:
    """Least common period of clocks at ``rates`` (Hz), as a multiple of ``step``, s."""
    per = Fraction(0)
    for r in rates:
        f = Fraction(r).limit_denominator(1000)
        if abs(float(f) - r) > 1e-9:
            raise ValueError(f"rate {r} Hz is not a simple rational number")
        p = 1 / f
        per = (
            p
            if per == 0
            else Fraction(
                math.lcm(per.numerator, p.numerator), math.gcd(per.denominator, p.denominator)
            )
        )
    st = Fraction(step).limit_denominator(10**6)
    n = per / st
    if n.denominator != 1:
        per = per * n.denominator
    return float(per)


Row = np.ndarray | None


@dataclass
class _Value:
    """A signal value in the lifted model: a row over the basis, and where it came from."""

    row: Row
    t_acq: float = math.nan  # camera: acquisition time of the frame, s
    t_src: float = math.nan  # EKF / IMU: time of the source sample, s


@dataclass
class MeasurementRecord:
    """What the controller read at one MPC instant (for the equivalent-delay LTI model).

    Attributes
    ----------
    t : float
        MPC instant, s.
    theta_age : float
        Age of theta_hat's information, s.
    omega_terms : list of (float, float)
        Camera-only: (weight 1/s, age s) of each held sample in omega_hat: the
        difference over ``velocity_window_s`` (+1/dt on the newest held value, -1/dt on
        the one a window old) or, with window 0, the least-squares slope;
        EKF: [(1, age of the gyro sample)].
    """

    t: float
    theta_age: float
    omega_terms: list[tuple[float, float]]


@dataclass
class LiftedLoop:
    """Exact linear periodic model of the sampled loop over its least common period.

    Attributes
    ----------
    case : LoopCase
        The loop.
    period : float
        Least common period T_L of all clocks, s.
    monodromy : control.StateSpace
        Discrete-time system ``z_{n+1} = Phi z_n`` at dt = T_L (autonomous: B = 0).
    state_names : list of str
        Names of the lifted state, in order.
    spectral_radius : float
        Largest |eigenvalue| of Phi, per period T_L.
    feedback : MpcFeedback
        The MPC gain used.
    records : list of MeasurementRecord
        What the MPC read at each of its instants in the period.
    """

    case: LoopCase
    period: float
    monodromy: control.StateSpace
    state_names: list[str]
    spectral_radius: float
    feedback: MpcFeedback
    records: list[MeasurementRecord]

    @property
    def spectral_radius_per_sample(self) -> float:
        """Spectral radius per MPC period T_s, ``rho^(T_s / T_L)`` (comparable across rates)."""
        return float(self.spectral_radius ** (self.feedback.ts / self.period))

    @property
    def growth_rate(self) -> float:
        """Equivalent continuous growth rate ln(rho) / T_L, 1/s (< 0: stable)."""
        return math.log(max(self.spectral_radius, 1e-300)) / self.period

    @property
    def stable(self) -> bool:
        """rho < 1."""
        return self.spectral_radius < 1.0


class _LinearLoopSim:
    """Linear mirror of :func:`components.closed_loop.run_closed_loop` on its 1 ms grid.

    Every block keeps its event logic (the same :class:`SampleClock` instants, queues
    and frame counters); every signal is a row vector expressing its deviation from the
    equilibrium as a linear function of the lifted state at ``t_a``. Before ``t_a`` only
    the structure (queues, counters, provenance) is tracked.
    """

    def __init__(
        self,
        case: LoopCase,
        fb: MpcFeedback,
        plant: PitchModel,
        ekf_gains: list[np.ndarray] | None,
        input_gain: float = 1.0,
    ) -> None:
        self.case = case
        self.fb = fb
        self.input_gain = input_gain
        h = case.step
        x0, _ = equilibrium(plant, fb.theta_op)
        A, _ = actuated_jacobian(x0, plant)
        self.a_row = A[1, :].copy()  # theta'' = a21 theta + a22 omega + a23 i
        self.decay = math.exp(-h / plant.tau_c)
        Ac = A[:2, :2]
        M = np.zeros((3, 3))
        M[:2, :2] = Ac
        M[:2, 2] = A[:2, 2]
        E = expm(M * h)
        self.Phi2 = E[:2, :2]
        self.Gam2 = E[:2, 2]
        self.theta0 = fb.theta_op
        self.L = case.plant.L
        self.ekf_gains = ekf_gains
        self.ekf_ops: list[tuple[str, float]] = []  # recorded in the period (structure pass)
        self.records: list[MeasurementRecord] = []
        self.numeric = False
        self.recording = False

        c = case.camera
        self.frame_clock = SampleClock(c.frame_rate_hz)
        self.hold_clock = SampleClock(c.hold_rate_hz)
        self.imu_clock = SampleClock(case.imu.rate_hz)
        self.est_clock = SampleClock(case.estimator.rate_hz)
        self.ctl_clock = SampleClock(case.mpc.rate_hz, phase_s=case.mpc.control_start_s)
        self.is_ekf = isinstance(case.estimator, EkfParams)
        z = _Value(None)
        # plant, driver, controller
        self.theta, self.omega, self.i = z, z, z
        self.command, self.u_prev = z, z
        self.pending: deque[tuple[float, _Value]] = deque()
        # camera
        self.cam_last: _Value | None = None
        self.pipeline: deque[tuple[float, _Value]] = deque()
        self.published = 0
        self.theta_cam = z
        # imu: samples in flight over the BLE link, (publish time, (gyro, acc_x, acc_z))
        self.gyro, self.acc_x, self.acc_z = z, z, z
        self.imu_pipeline: deque[tuple[float, tuple[_Value, _Value, _Value]]] = deque()
        self.imu_delivered = 0
        # estimator
        self.last_frame = 0
        self.theta_hat, self.omega_hat, self.bias_hat = z, z, z
        self.theta_out = z  # EKF: the published estimate (theta_hat is its prior)
        self.samples: deque[tuple[float, _Value]] = deque(
            maxlen=getattr(case.estimator, "window", 2)
        )
        # camera-only, velocity_window_s > 0: (poll instant, held theta_cam, frame > 0)
        self.velocity_window = float(getattr(case.estimator, "velocity_window_s", 0.0))
        self.held: deque[tuple[float, _Value, bool]] = deque()
        self._omega_terms: list[tuple[float, float]] = []
        self.gain_index = 0

    # ---- lifted state ---------------------------------------------------------------
    def _slots(self) -> list[tuple[str, Callable[[], _Value], Callable[[_Value], None]]]:
        """(name, getter, setter) of every stored signal, in canonical order."""
        s: list[tuple[str, Callable[[], _Value], Callable[[_Value], None]]] = []

        def attr(name: str) -> None:
            s.append((name, lambda: getattr(self, name), lambda v: setattr(self, name, v)))

        names = ["theta", "omega", "i", "command", "u_prev", "theta_cam", "theta_hat", "omega_hat"]
        if self.is_ekf:  # the camera-only estimator reads neither the IMU nor a bias
            names += ["gyro", "acc_x", "acc_z", "bias_hat", "theta_out"]
        for name in names:
            attr(name)
        if self.cam_last is not None:
            s.append(("cam_last", lambda: self.cam_last, lambda v: setattr(self, "cam_last", v)))  # type: ignore[arg-type, return-value]
        for label, q in (
            ("pipeline", self.pipeline),
            ("pending", self.pending),
            ("samples", self.samples),
        ):
            for k in range(len(q)):

                def get(q: deque[tuple[float, _Value]] = q, k: int = k) -> _Value:
                    return q[k][1]

                def put(v: _Value, q: deque[tuple[float, _Value]] = q, k: int = k) -> None:
                    q[k] = (q[k][0], v)

                s.append((f"{label}[{k}]", get, put))
        for k in range(len(self.imu_pipeline) if self.is_ekf else 0):
            for j, channel in enumerate(("gyro", "acc_x", "acc_z")):

                def get_imu(k: int = k, j: int = j) -> _Value:
                    return self.imu_pipeline[k][1][j]

                def put_imu(v: _Value, k: int = k, j: int = j) -> None:
                    t_pub, sample = self.imu_pipeline[k]
                    values = list(sample)
                    values[j] = v
                    self.imu_pipeline[k] = (t_pub, (values[0], values[1], values[2]))

                s.append((f"imu_pipeline[{k}].{channel}", get_imu, put_imu))
        for k in range(len(self.held)):

            def get_held(k: int = k) -> _Value:
                return self.held[k][1]

            def put_held(v: _Value, k: int = k) -> None:
                t_k, _, valid = self.held[k]
                self.held[k] = (t_k, v, valid)

            s.append((f"held[{k}]", get_held, put_held))
        return s

    def start_numeric(self) -> list[str]:
        """Give every stored signal a unit basis row; returns the state names."""
        slots = self._slots()
        n = len(slots)
        for k, (_, get, put) in enumerate(slots):
            v = get()
            row = np.zeros(n)
            row[k] = 1.0
            put(_Value(row, v.t_acq, v.t_src))
        self.n = n
        self.numeric = True
        return [name for name, _, _ in slots]

    def read_state(self) -> np.ndarray:
        """Rows of every stored signal in canonical order: the monodromy matrix."""
        rows = [get().row for _, get, _ in self._slots()]
        return np.array(rows)

    # ---- helpers ----------------------------------------------------------------------
    def lin(self, *terms: tuple[float, _Value]) -> Row:
        if not self.numeric:
            return None
        out = np.zeros(self.n)
        for c, v in terms:
            if c != 0.0:
                out = out + c * v.row  # type: ignore[operator]
        return out

    # ---- one communication step (same order as run_closed_loop) ---------------------
    def step(self, t: float) -> None:
        h = self.case.step
        self._imu(t, h)
        self._camera(t, h)
        self._estimator(t, h)
        self._controller(t, h)
        self._driver_plant()

    def _imu(self, t: float, h: float) -> None:
        th0 = self.theta0
        for instant in self.imu_clock.due(t, h):
            a = self.a_row
            gyro = _Value(self.lin((1.0, self.omega)), t_src=t)
            acc_x = _Value(self.lin((G * math.cos(th0), self.theta)), t_src=t)
            acc_z = _Value(
                self.lin(
                    (-G * math.sin(th0) + self.L * a[0], self.theta),
                    (self.L * a[1], self.omega),
                    (self.L * a[2], self.i),
                ),
                t_src=t,
            )
            self.imu_pipeline.append((instant + self.case.imu.latency_s, (gyro, acc_x, acc_z)))
        for gyro, acc_x, acc_z in deliver(self.imu_pipeline, t):
            self.gyro, self.acc_x, self.acc_z = gyro, acc_x, acc_z
            self.imu_delivered += 1

    def _camera(self, t: float, h: float) -> None:
        lat = self.case.camera.latency_s
        frames = list(self.frame_clock.due(t, h))
        holds = list(self.hold_clock.due(t, h))
        fi = 0
        for th in holds:
            while fi < len(frames) and frames[fi] <= th + 1e-9:
                self.cam_last = _Value(self.lin((1.0, self.theta)), t_acq=t)
                fi += 1
            if self.cam_last is None:
                self.cam_last = _Value(self.lin((1.0, self.theta)), t_acq=t)
            self.pipeline.append((th + lat, self.cam_last))
        while fi < len(frames):
            self.cam_last = _Value(self.lin((1.0, self.theta)), t_acq=t)
            fi += 1
        for v in deliver(self.pipeline, t):
            self.published += 1
            self.theta_cam = v

    def _estimator(self, t: float, h: float) -> None:
        for instant in self.est_clock.due(t, h):
            if self.is_ekf:
                self._ekf_step(instant)
            else:
                self._camera_only_step(instant)

    def _held_difference(self, instant: float, window: float) -> None:
        """:meth:`CameraOnlyEstimator._difference`: omega_hat from the held camera value
        now and the newest one at least one window old (``frame > 0`` for both)."""
        held = self.held
        held.append((instant, self.theta_cam, self.published > 0))
        while len(held) > 1 and held[1][0] <= instant - window + 1e-9:
            held.popleft()
        t0, v0, ok0 = held[0]
        if instant - t0 >= window - 1e-9 and ok0 and self.published > 0:
            dt = instant - t0
            self.omega_hat = _Value(self.lin((1.0 / dt, self.theta_cam), (-1.0 / dt, v0)))
            self._omega_terms = [(1.0 / dt, self.theta_cam.t_acq), (-1.0 / dt, v0.t_acq)]

    def _camera_only_step(self, instant: float) -> None:
        """One poll of :class:`components.estimators.CameraOnlyEstimator`."""
        window = self.velocity_window
        if window > 0.0:
            self._held_difference(instant, window)
        if self.published == self.last_frame:
            return
        self.last_frame = self.published
        self.theta_hat = self.theta_cam
        if window > 0.0:
            return  # the frame samples only feed the least-squares slope (window = 0)
        self.samples.append((instant, self.theta_cam))
        if len(self.samples) >= 2:
            ts = np.array([s[0] for s in self.samples])
            ts = ts - ts.mean()
            w = ts / (ts @ ts)
            v = _Value(
                self.lin(*((float(wk), s[1]) for wk, s in zip(w, self.samples, strict=True)))
            )
            v.t_src = math.nan
            self.omega_hat = v
            self._omega_terms = [
                (float(wk), s[1].t_acq) for wk, s in zip(w, self.samples, strict=True)
            ]

    def _ekf_gain(self, kind: str, dt: float) -> np.ndarray:
        if self.recording and not self.numeric:
            self.ekf_ops.append((kind, dt))
        if not self.numeric or self.ekf_gains is None:
            return np.zeros((2, 2))
        g = self.ekf_gains[self.gain_index]
        self.gain_index += 1
        return g

    def _ekf_step(self, instant: float) -> None:
        """One sample of :class:`components.estimators.Ekf`: correct the prior with the
        accelerometer (and the camera when a new frame arrived), publish, then propagate
        to the next sample with the gyro sample (the order of the component)."""
        assert isinstance(self.case.estimator, EkfParams)
        if self.imu_delivered == 0:
            return  # the component keeps its initial prior until an IMU sample arrives
        dt = 1.0 / self.case.estimator.rate_hz
        th0 = self.theta0
        # accelerometer update, H = [[g cos th0, 0], [-g sin th0, 0]]
        K = self._ekf_gain("acc", dt)
        Ha = (G * math.cos(th0), -G * math.sin(th0))
        innov = [(self.acc_x, Ha[0]), (self.acc_z, Ha[1])]
        new = []
        for r, base in ((0, self.theta_hat), (1, self.bias_hat)):
            terms: list[tuple[float, _Value]] = [(1.0, base)]
            for j, (z, hj) in enumerate(innov):
                terms.append((float(K[r, j]), z))
                terms.append((-float(K[r, j]) * hj, self.theta_hat))
            new.append(_Value(self.lin(*terms)))
        self.theta_hat, self.bias_hat = new
        if self.published != self.last_frame:
            self.last_frame = self.published
            Kc = self._ekf_gain("cam", dt)
            th, b = self.theta_hat, self.bias_hat
            k0, k1 = float(Kc[0, 0]), float(Kc[1, 0])
            self.theta_hat = _Value(self.lin((1.0 - k0, th), (k0, self.theta_cam)))
            self.bias_hat = _Value(self.lin((1.0, b), (-k1, th), (k1, self.theta_cam)))
        # publish the posterior at t_k
        self.theta_out = _Value(self.theta_hat.row, t_src=instant)
        self.omega_hat = _Value(
            self.lin((1.0, self.gyro), (-1.0, self.bias_hat)), t_src=self.gyro.t_src
        )
        # propagate: theta <- theta + dt (y_g - b), b <- b
        self._ekf_gain("predict", dt)
        self.theta_hat = _Value(
            self.lin((1.0, self.theta_hat), (-dt, self.bias_hat), (dt, self.gyro))
        )

    def _controller(self, t: float, h: float) -> None:
        fb = self.fb
        for instant in self.ctl_clock.due(t, h):
            K = fb.K[0]
            cmd = _Value(
                self.lin(
                    (-float(K[0]), self.theta_out if self.is_ekf else self.theta_hat),
                    (-float(K[1]), self.omega_hat),
                    (-float(K[2]), self.i),
                    (-fb.K_prev, self.u_prev),
                )
            )
            if self.recording and not self.numeric:
                self._record(instant)
            self.u_prev = cmd
            self.pending.append((instant + fb.delay, cmd))
        end = t + h
        while self.pending and self.pending[0][0] <= end + 1e-9:
            self.command = self.pending.popleft()[1]

    def _record(self, instant: float) -> None:
        if self.is_ekf:
            dt = 1.0 / self.case.estimator.rate_hz
            rec = MeasurementRecord(
                instant,
                instant - self.theta_out.t_src + dt / 2,
                [(1.0, instant - self.omega_hat.t_src)],
            )
        else:
            rec = MeasurementRecord(
                instant,
                instant - self.theta_hat.t_acq,
                [(w, instant - ta) for w, ta in self._omega_terms],
            )
        self.records.append(rec)

    def _driver_plant(self) -> None:
        d = self.decay
        g = self.input_gain
        i_new = _Value(self.lin((d, self.i), ((1.0 - d) * g, self.command)))
        P, Gm = self.Phi2, self.Gam2
        th = _Value(self.lin((P[0, 0], self.theta), (P[0, 1], self.omega), (Gm[0], i_new)))
        om = _Value(self.lin((P[1, 0], self.theta), (P[1, 1], self.omega), (Gm[1], i_new)))
        self.theta, self.omega, self.i = th, om, i_new


def _ekf_periodic_gains(
    ops: list[tuple[str, float]],
    est: EkfParams,
    theta0: float,
    tol: float = 1e-13,
    iterations: int = 5000,
) -> list[np.ndarray]:
    """Kalman gains of the EKF's periodic steady state over one period of ``ops``.

    The covariance recursion of :class:`components.estimators.Ekf` (filterpy: predict
    ``P = F P F' + Q``; Joseph-form updates) with the Jacobians at theta0 is iterated
    over the period until P repeats; returns the gain of every update in order
    (a zero matrix for a predict).
    """
    dt = 1.0 / est.rate_hz
    F = np.array([[1.0, -dt], [0.0, 1.0]])
    Q = np.diag([(est.sigma_gyro * dt) ** 2, est.sigma_bias_walk**2 * dt])
    Ha = np.array([[G * math.cos(theta0), 0.0], [-G * math.sin(theta0), 0.0]])
    Ra = np.eye(2) * est.sigma_acc**2
    Hc = np.array([[1.0, 0.0]])
    Rc = np.array([[est.sigma_cam**2]])
    I2 = np.eye(2)

    def run(P: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        gains: list[np.ndarray] = []
        for kind, _ in ops:
            if kind == "predict":
                P = F @ P @ F.T + Q
                gains.append(np.zeros((2, 2)))
                continue
            H, R = (Ha, Ra) if kind == "acc" else (Hc, Rc)
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
            IKH = I2 - K @ H
            P = IKH @ P @ IKH.T + K @ R @ K.T
            gains.append(K)
        return P, gains

    P = np.diag([est.var_theta0, est.var_bias0])
    if iterations == 1:
        return run(P)[1]
    for _ in range(iterations):
        P_new, gains = run(P)
        if np.max(np.abs(P_new - P)) <= tol * max(1e-30, float(np.max(np.abs(P)))):
            return gains
        P = P_new
    return run(P)[1]


def lifted_loop(case: LoopCase, input_gain: float = 1.0) -> LiftedLoop:
    """Exact linear periodic model of the sampled loop at the equilibrium of theta_ref.

    Parameters
    ----------
    case : LoopCase
        The loop.
    input_gain : float
        Extra gain k on the plant input (the command into the drivers), 1; used to
        find the lifted model's gain margin (:func:`lifted_gain_margin`).

    Returns
    -------
    LiftedLoop
        The monodromy over the least common period T_L as a discrete
        :class:`control.StateSpace` and its spectral radius.
    """
    mode = "diagonal" if case.mpc.pattern == 0 else "vertical"
    plant = plant_model(mode, case.plant, case.driver)
    fb = mpc_feedback(case.mpc, case.theta_ref, plant)
    rates = [
        case.mpc.rate_hz,
        case.camera.frame_rate_hz,
        case.camera.hold_rate_hz,
        case.imu.rate_hz,
        case.estimator.rate_hz,
    ]
    period = _lcm_period(rates, case.step)
    h = case.step
    warm = (
        case.mpc.control_start_s + fb.delay + case.camera.latency_s + 3.0 / case.camera.hold_rate_hz
    )
    n_a = math.ceil(warm / period) * round(period / h)
    n_b = n_a + round(period / h)

    # Pass 1: structure only; record the EKF's operations and what the MPC reads.
    sim = _LinearLoopSim(case, fb, plant, None, input_gain)
    for k in range(n_b):
        if k == n_a:
            sim.recording = True
        sim.step(k * h)
    gains = None
    if isinstance(case.estimator, EkfParams):
        gains = _ekf_periodic_gains(sim.ekf_ops, case.estimator, fb.theta_op)
    records = sim.records

    # Pass 2: numeric over one period from t_a.
    sim = _LinearLoopSim(case, fb, plant, gains, input_gain)
    for k in range(n_a):
        sim.step(k * h)
    names = sim.start_numeric()
    for k in range(n_a, n_b):
        sim.step(k * h)
    if len(sim._slots()) != len(names):
        raise RuntimeError("lifted model: the loop's queues are not periodic over T_L")
    Phi = sim.read_state()
    n = Phi.shape[0]
    sys = control.ss(Phi, np.zeros((n, 1)), np.zeros((1, n)), np.zeros((1, 1)), dt=period)
    rho = float(np.max(np.abs(sys.poles())))
    return LiftedLoop(
        case=case,
        period=period,
        monodromy=sys,
        state_names=names,
        spectral_radius=rho,
        feedback=fb,
        records=records,
    )


def linear_response(
    case: LoopCase, initial: dict[str, float], stop_time: float
) -> tuple[np.ndarray, np.ndarray, MpcFeedback]:
    """Time response of the linear sampled loop from t = 0 (no warm-up), on the 1 ms grid.

    Parameters
    ----------
    case : LoopCase
        The loop; its MPC must start at t = 0 (``control_start_s = 0``) for the
        response to mean anything.
    initial : dict of str to float
        Initial deviations from the operating point (theta_op, 0, i*) of the stored
        signals named as in :attr:`LiftedLoop.state_names` at t = 0 (``theta`` rad,
        ``omega`` rad/s, ``i`` A, ``command`` A, ``theta_hat`` rad, ...); others 0.
    stop_time : float
        Duration, s.

    Returns
    -------
    time : ndarray
        s, every communication step.
    theta : ndarray
        Pitch deviation from theta_op, rad.
    feedback : MpcFeedback
        The MPC's linear model (theta_op is the operating point).
    """
    mode = "diagonal" if case.mpc.pattern == 0 else "vertical"
    plant = plant_model(mode, case.plant, case.driver)
    fb = mpc_feedback(case.mpc, case.theta_ref, plant)
    h = case.step
    n_steps = round(stop_time / h)
    sim = _LinearLoopSim(case, fb, plant, None)
    for k in range(n_steps):
        sim.recording = True
        sim.step(k * h)
    gains = None
    if isinstance(case.estimator, EkfParams):
        gains = _ekf_transient_gains(sim.ekf_ops, case.estimator, fb.theta_op)
    sim = _LinearLoopSim(case, fb, plant, gains)
    names = sim.start_numeric()
    unknown = set(initial) - set(names)
    if unknown:
        raise ValueError(f"linear_response: unknown initial signals {sorted(unknown)}")
    z0 = np.array([initial.get(n, 0.0) for n in names])
    theta = np.empty(n_steps + 1)
    theta[0] = float(sim.theta.row @ z0)  # type: ignore[operator]
    for k in range(n_steps):
        sim.step(k * h)
        theta[k + 1] = float(sim.theta.row @ z0)  # type: ignore[operator]
    return np.arange(n_steps + 1) * h, theta, fb


def _ekf_transient_gains(
    ops: list[tuple[str, float]], est: EkfParams, theta0: float
) -> list[np.ndarray]:
    """Kalman gains of the EKF from its initial covariance (not the periodic steady state)."""
    return _ekf_periodic_gains(ops, est, theta0, iterations=1)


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


# --------------------------------------------------------------------------------------
# LTI approximation at the MPC rate: loop broken at the plant input, margins
# --------------------------------------------------------------------------------------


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
    mode = "diagonal" if case.mpc.pattern == 0 else "vertical"
    P = linear_plant(plant_model(mode, case.plant, case.driver), fb.theta_op)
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


# --------------------------------------------------------------------------------------
# Stability map
# --------------------------------------------------------------------------------------

DEFAULT_MPC_RATES = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.5, 15.0, 20.0, 25.0)
DEFAULT_CAMERA_RATES = (1.0, 2.0, 3.0, 5.0, 6.0, 10.0, 15.0, 30.0)


def map_case(
    estimator: str, mpc_rate_hz: float, camera_rate_hz: float, base: LoopCase | None = None
) -> LoopCase:
    """The loop with the given estimator, MPC rate and camera hold rate (defaults otherwise)."""
    base = base or LoopCase()
    est: CameraOnlyParams | EkfParams
    if estimator == "ekf":
        est = (
            base.estimator
            if isinstance(base.estimator, EkfParams)
            else EkfParams(theta0=base.estimator.theta0)
        )
    elif estimator == "camera_only":
        est = (
            base.estimator
            if isinstance(base.estimator, CameraOnlyParams)
            else CameraOnlyParams(theta0=base.estimator.theta0)
        )
    else:
        raise ValueError(f"unknown estimator {estimator!r}; expected one of {ESTIMATORS}")
    return replace(
        base,
        mpc=replace(base.mpc, rate_hz=mpc_rate_hz),
        camera=replace(base.camera, hold_rate_hz=camera_rate_hz),
        estimator=est,
    )


def stability_map(
    mpc_rates: Sequence[float] = DEFAULT_MPC_RATES,
    camera_rates: Sequence[float] = DEFAULT_CAMERA_RATES,
    estimators: Sequence[str] = ESTIMATORS,
    base: LoopCase | None = None,
) -> list[dict[str, float | str | bool]]:
    """Rows of ``stability_map.csv``: the lifted loop over MPC rate x camera rate.

    ``spectral_radius`` is per MPC period (``rho_L^(T_s/T_L)``); ``stable`` is rho < 1.
    """
    rows: list[dict[str, float | str | bool]] = []
    for est in estimators:
        for fm in mpc_rates:
            for fc in camera_rates:
                lf = lifted_loop(map_case(est, fm, fc, base))
                rows.append(
                    {
                        "mpc_rate_hz": fm,
                        "camera_rate_hz": fc,
                        "estimator": est,
                        "spectral_radius": lf.spectral_radius_per_sample,
                        "stable": lf.stable,
                        "period_s": lf.period,
                        "growth_rate_1_s": lf.growth_rate,
                    }
                )
    return rows


PAPER_CASES = {
    "mpc_cam30": "camera-only, camera 30 Hz (paper case B)",
    "mpc_cam5": "camera-only, camera 5 Hz (paper case C)",
    "mpc_ekf_cam1": "EKF, camera 1 Hz (paper case D)",
}
