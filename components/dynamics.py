"""The one pitch-dynamics model, in python-control's ``f(t, x, u, params)`` form.

The plant (:mod:`components.plant`), the MPC's prediction model
(:mod:`components.controllers`) and the linear analysis (``capsule_cosim.harness.analysis``)
all call these functions, so they cannot disagree.

Pitch dynamics (paper, section III-A, with a viscous contact damping)::

    I_p theta'' = alpha * sum_k i_k tau_k(theta) - m g L cos(theta) - c_theta theta'

With the driver (paper III-B) ``i' = (u_cmd - i) / tau_c`` and a fixed excitation
pattern p (coil currents ``i_k = p_k i``), the control-oriented state is
``x = [theta, omega, i]`` with input ``u = u_cmd`` (paper III-B).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm

from .actuation import TorqueMap, load_table
from .parameters import DIAGONAL, VERTICAL, DriverParams, G, PlantParams


@dataclass(frozen=True)
class PitchModel:
    """Numbers of the pitch dynamics, resolved once from the parameters.

    Attributes
    ----------
    I_p : float
        Moment of inertia about the contact point, kg m^2.
    mgL : float
        Gravity moment amplitude m g L, N m.
    alpha : float
        Torque-map scale, 1.
    c_theta : float
        Contact damping, N m s/rad.
    torque_map : TorqueMap
        Per-ampere pitch moment of each coil, tau_k(theta), N m/A.
    pattern : tuple of 4 float
        Excitation pattern p (coil currents per ampere of u), 1.
    tau_c : float
        Driver time constant, s.
    """

    I_p: float
    mgL: float
    alpha: float
    c_theta: float
    torque_map: TorqueMap
    pattern: tuple[float, float, float, float] = DIAGONAL
    tau_c: float = DriverParams.tau_c

    @classmethod
    def from_params(
        cls,
        plant: PlantParams,
        *,
        pattern: tuple[float, float, float, float] = DIAGONAL,
        tau_c: float = DriverParams.tau_c,
        torque_map: TorqueMap | None = None,
    ) -> PitchModel:
        """Build from :class:`PlantParams` (loads the actuation table unless given)."""
        if torque_map is None:
            torque_map = TorqueMap(load_table(plant.table_path or None))
        return cls(
            I_p=plant.I_p,
            mgL=plant.m * G * plant.L,
            alpha=plant.alpha,
            c_theta=plant.c_theta,
            torque_map=torque_map,
            pattern=pattern,
            tau_c=tau_c,
        )

    def pattern_tau(self, theta: float) -> float:
        """alpha * sum_k p_k tau_k(theta): pitch moment per ampere of the pattern, N m/A."""
        t = self.torque_map.tau_per_amp(theta)
        p = self.pattern
        return self.alpha * (t[0] * p[0] + t[1] * p[1] + t[2] * p[2] + t[3] * p[3])

    def pattern_dtau(self, theta: float) -> float:
        """d/dtheta of :meth:`pattern_tau`, N m/(A rad)."""
        t = self.torque_map.dtau_per_amp(theta)
        p = self.pattern
        return self.alpha * (t[0] * p[0] + t[1] * p[1] + t[2] * p[2] + t[3] * p[3])

    def equilibrium_current(self, theta0: float) -> float:
        """Pattern current i0 (A) with alpha i0 tau_p(theta0) = m g L cos(theta0) (static balance)."""
        tau = self.pattern_tau(theta0)
        if tau == 0.0:
            return math.inf
        return self.mgL * math.cos(theta0) / tau


def pitch_stiffness(model: PitchModel, theta: float) -> float:
    """Restoring stiffness ``K = -d/dtheta (alpha i0 tau_p - m g L cos)`` (N m/rad) at the
    static equilibrium ``theta`` (rad), with the pattern current i0 that holds it."""
    i0 = model.equilibrium_current(theta)
    return -(i0 * model.pattern_dtau(theta) + model.mgL * math.sin(theta))


def pitch_mode_hz(model: PitchModel, theta: float) -> float:
    """Undamped pitch-mode frequency ``sqrt(K / I_p) / 2 pi`` (Hz) at the equilibrium
    ``theta`` (rad); 0 where the equilibrium is statically unstable (K <= 0)."""
    k = pitch_stiffness(model, theta)
    return math.sqrt(k / model.I_p) / (2.0 * math.pi) if k > 0.0 else 0.0


def holding_pattern(
    diagonal: PitchModel, target: float, limit: float
) -> tuple[float, float, float, float]:
    """The excitation pattern that holds ``target`` (rad) with at most ``limit`` (A).

    The diagonal pair (coils 1 and 3) within its reach; beyond it, the pair with the
    least share lambda of coils 2 and 4, ``p = (1, lambda, 1, lambda)``, that holds
    ``target`` at ``limit``: ``alpha (tau_13 + lambda tau_24) limit = m g L cos(theta)``.
    lambda grows continuously from 0 at the pair's reach, so a trajectory passing the
    reach changes the moment per ampere smoothly; lambda = 1 is the paper's vertical
    pattern (all four coils, II-D), whose holding current alone is too flat to regulate
    (0.194-0.310 A over 0-60 deg).
    """
    t = diagonal.torque_map.tau_per_amp(target)
    t13, t24 = t[0] + t[2], t[1] + t[3]
    need = diagonal.mgL * math.cos(target) / (diagonal.alpha * limit)  # N m/A
    if t13 >= need:
        return DIAGONAL
    if t24 <= 0.0:
        return VERTICAL
    share = min((need - t13) / t24, 1.0)
    return (1.0, share, 1.0, share)


def fold_current(model: PitchModel) -> float:
    """The largest pattern current (A) for which the static equilibria rising from the
    lower stop still exist; ``inf`` where they reach a pitch at which the pattern's
    moment vanishes (the holding current grows without bound there).

    Along that branch the holding current ``i_eq(theta)`` rises (``K = tau_p
    di_eq/dtheta > 0``, :func:`pitch_stiffness`) until it folds over into the saddles
    above. A current held above the fold leaves no equilibrium below the upper stop,
    where the gravity moment vanishes and the pattern pins the capsule. Scanned on
    :meth:`TorqueMap.tau_grid`, whose largest value is a lower bound of the fold.
    """
    theta, tau = model.torque_map.tau_grid()
    moment = model.alpha * (tau @ np.asarray(model.pattern, dtype=float))
    held = moment > 0.0
    end = len(theta) if held.all() else int(np.argmin(held))  # first pitch not held
    if end == 0:
        return 0.0
    i_eq = model.mgL * np.cos(theta[:end]) / moment[:end]
    falls = np.flatnonzero(np.diff(i_eq) < 0.0)
    return float(i_eq[falls[0]]) if falls.size else math.inf


def holding_reach(model: PitchModel, limit: float, blended: bool, authority: float = 0.0) -> float:
    """The highest pitch (rad) up to which every pitch from the lower stop is a stable
    static equilibrium (``K > 0``) with a current in ``[0, limit]`` (A): with the pattern
    of ``model``, or, ``blended``, with :func:`holding_pattern` (``model`` the diagonal
    pair's). Scanned on a 0.1 deg grid from the lower stop; the lower stop itself when
    even it is not held.

    ``blended``, each pitch's pattern must also keep its equilibria for every current up
    to ``authority`` (A; the controller's amplitude bound, 0 for none): its
    :func:`fold_current` at least ``authority``. A controller that may command more
    than the fold of its target's pattern drives the pitch over the saddle onto the
    upper stop.
    """
    tm = model.torque_map
    lo, hi = tm.theta_min, tm.theta_max
    n = max(1, math.ceil(math.degrees(hi - lo) / 0.1))
    reach = lo
    folds: dict[tuple[float, ...], float] = {}  # the pair repeats up to its own reach
    for k in range(n + 1):
        theta = lo + (hi - lo) * k / n
        m = replace(model, pattern=holding_pattern(model, theta, limit)) if blended else model
        i0 = m.equilibrium_current(theta)
        if not (0.0 <= i0 <= limit * (1.0 + 1e-9) and pitch_stiffness(m, theta) > 0.0):
            break
        if blended and authority > 0.0:
            fold = folds.get(m.pattern)
            if fold is None:
                fold = folds[m.pattern] = fold_current(m)
            if fold < authority:
                break
        reach = theta
    return reach


def pitch_acceleration(theta: float, omega: float, torque: float, p: PitchModel) -> float:
    """theta'' (rad/s^2) for a magnetic moment ``torque`` = sum_k i_k tau_k (N m, before alpha)."""
    return (p.alpha * torque - p.mgL * math.cos(theta) - p.c_theta * omega) / p.I_p


def pitch_rhs(
    t: float, x: tuple[float, float], u: tuple[float, float, float, float], params: PitchModel
) -> tuple[float, float]:
    """Plant dynamics: x = (theta [rad], omega [rad/s]), u = coil currents i1..i4 [A].

    Returns (theta', omega'). Free flight only: the hard stops are the plant's contact law.
    """
    theta, omega = x
    return omega, pitch_acceleration(theta, omega, params.torque_map.torque(theta, u), params)


def contact_acceleration(
    theta: float, omega: float, acc: float, theta_min: float, theta_max: float, tol: float = 0.0
) -> float:
    """Unilateral contact at the hard stops: the stop carries a moment pushing into it.

    Within ``tol`` (rad) of a stop, not moving away from it, a free acceleration into
    the stop is cancelled by the contact reaction (returns 0); otherwise ``acc``.
    This is the plant's resting rule (:class:`components.plant.Plant`).
    """
    if theta <= theta_min + tol and omega <= 0.0 and acc < 0.0:
        return 0.0
    if theta >= theta_max - tol and omega >= 0.0 and acc > 0.0:
        return 0.0
    return acc


def actuated_rhs(t: float, x: np.ndarray, u: np.ndarray, params: PitchModel) -> np.ndarray:
    """Control-oriented dynamics: x = [theta, omega, i] (rad, rad/s, A), u = [u_cmd] (A).

    Returns x', shape (3,). Coil currents are ``p_k * i`` for the pattern p.
    """
    theta, omega, i = float(x[0]), float(x[1]), float(x[2])
    ucmd = float(np.asarray(u).reshape(-1)[0])
    p = params.pattern
    _, acc = pitch_rhs(t, (theta, omega), (p[0] * i, p[1] * i, p[2] * i, p[3] * i), params)
    return np.array([omega, acc, (ucmd - i) / params.tau_c])


def actuated_jacobian(x: np.ndarray, params: PitchModel) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians A = df/dx (3, 3) and B = df/du (3, 1) of :func:`actuated_rhs`."""
    theta, _, i = float(x[0]), float(x[1]), float(x[2])
    dacc_dtheta = (i * params.pattern_dtau(theta) + params.mgL * math.sin(theta)) / params.I_p
    A = np.array(
        [
            [0.0, 1.0, 0.0],
            [dacc_dtheta, -params.c_theta / params.I_p, params.pattern_tau(theta) / params.I_p],
            [0.0, 0.0, -1.0 / params.tau_c],
        ]
    )
    B = np.array([[0.0], [0.0], [1.0 / params.tau_c]])
    return A, B


def discretize_affine(
    x0: np.ndarray,
    u0: float,
    ts: float,
    params: PitchModel,
    contact: tuple[float, float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of the linearisation at (x0, u0) over T_s.

    Returns (A_k (3, 3), B_k (3, 1), d_k (3,)) with
    ``x_{k+1} = A_k x_k + B_k u_k + d_k`` (paper III-B): exact for the affine model
    ``x' = f(x0, u0) + A (x - x0) + B (u - u0)``.

    ``contact = (theta_min, theta_max, tol)`` applies :func:`contact_acceleration` to
    f(x0, u0): resting on a stop, the model's drift is the contact-held rest, not a
    free fall through the stop (which would make the QP's predictions diverge).
    """
    A, B = actuated_jacobian(x0, params)
    f0 = actuated_rhs(0.0, x0, np.array([u0]), params)
    if contact is not None:
        held = contact_acceleration(float(x0[0]), float(x0[1]), float(f0[1]), *contact)
        if held != f0[1]:  # resting on a stop: no motion, no acceleration
            f0[0] = f0[1] = 0.0
    c = f0 - A @ x0 - B[:, 0] * u0
    M = np.zeros((5, 5))
    M[:3, :3] = A
    M[:3, 3] = B[:, 0]
    M[:3, 4] = c
    E = expm(M * ts)
    return E[:3, :3], E[:3, 3:4], E[:3, 4]
