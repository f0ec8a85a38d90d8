"""Linearisation of the capsule pitch plant at its equilibria (paper II-III).

For a pitch theta0 and an excitation mode: the static-balance current i0
(``alpha i0 tau_p(theta0) = m g L cos(theta0)``), the continuous linearisation
``x' = A x + B u`` of :func:`components.dynamics.actuated_rhs` (x = [theta, omega, i],
u = u_cmd) as a :class:`control.StateSpace`, cross-checked against
:func:`control.linearize` of a :func:`control.nlsys` built on the same right-hand side,
its poles, natural frequency and damping ratio (or growth rate), controllability and
observability; and a central-difference Jacobian to check the analytic one.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from capsule_cosim.components.dynamics import PitchModel, actuated_jacobian, actuated_rhs
from capsule_cosim.components.parameters import PATTERNS, DriverParams, PlantParams

MODES = ("diagonal", "vertical")
"""Excitation modes (paper II-D): diagonal pair (coils 1, 3) and vertical (all four)."""
I_MAX_A = 1.0
"""Current limit per coil, A (paper II-B); |i0| above it is flagged."""


def pattern_mode(pattern: int) -> str:
    """Excitation mode of an ``MpcParams.pattern`` index (1: vertical, otherwise diagonal).

    Pattern 2 chooses from the target: the diagonal pair within its reach (up to about
    33 deg), which covers the analysed operating points.
    """
    return "vertical" if pattern == 1 else "diagonal"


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
