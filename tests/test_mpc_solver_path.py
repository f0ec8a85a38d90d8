"""The MPC's solver path: the exact equality-constrained solve, OSQP, and their agreement.

The controller solves a step exactly through one KKT factorisation of its model when no
amplitude or slew bound is active (components/qp.py), and calls OSQP otherwise; it
re-sends OSQP's constraint matrix only when the model changed. These tests hold the
shortcut to the same optimum as OSQP, and the closed loop, with either saving, to a
stated tolerance.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from capsule_cosim.components.closed_loop import paper_config, run_closed_loop
from capsule_cosim.components.controllers import MpcController
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.components.qp import EqualityKkt

LOOP_TOLERANCE_DEG = 0.01
"""Largest pitch difference allowed between the shortcut and OSQP-only loops, deg: the
solvers differ by OSQP's tolerance (1e-5), which the stable loop does not amplify."""


def random_qp(seed: int) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, int, np.ndarray]:
    """A convex QP with 4 equality rows and 3 bound rows on 8 variables."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(8, 8))
    P = sp.csc_matrix(M @ M.T + 8 * np.eye(8))
    A = sp.csc_matrix(rng.normal(size=(7, 8)))
    return sp.triu(P, format="csc"), rng.normal(size=8), A, 4, rng.normal(size=4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kkt_solution_meets_the_optimality_conditions(seed: int) -> None:
    P_upper, q, A, n_eq, b = random_qp(seed)
    kkt = EqualityKkt(P_upper, A, n_eq)
    kkt.factor(A.data)
    z = kkt.solve(q, b)
    E = A.toarray()[:n_eq]
    P = (P_upper + P_upper.T - sp.diags(P_upper.diagonal())).toarray()
    assert np.allclose(E @ z, b, atol=1e-12)
    # Stationarity: P z + q lies in the row space of E.
    lam, *_ = np.linalg.lstsq(E.T, -(P @ z + q), rcond=None)
    assert np.allclose(P @ z + q + E.T @ lam, 0.0, atol=1e-10)


def test_kkt_equals_osqp_when_no_bound_is_active() -> None:
    P_upper, q, A, n_eq, b = random_qp(3)
    kkt = EqualityKkt(P_upper, A, n_eq)
    kkt.factor(A.data)
    z = kkt.solve(q, b)
    lo = np.concatenate([b, np.full(3, -1e3)])
    hi = np.concatenate([b, np.full(3, 1e3)])
    solver = osqp.OSQP()
    solver.setup(P_upper, q, A, lo, hi, verbose=False, eps_abs=1e-10, eps_rel=1e-10)
    res = solver.solve(raise_error=True)
    assert np.allclose(z, res.x, atol=1e-7)


def test_kkt_refuses_to_solve_before_it_is_factorised() -> None:
    P_upper, q, A, n_eq, b = random_qp(4)
    with pytest.raises(RuntimeError, match="before factor"):
        EqualityKkt(P_upper, A, n_eq).solve(q, b)


def settled_controller(exact: int) -> MpcController:
    ctl = MpcController(MpcParams(exact_unconstrained=exact))
    ctl.u.update(theta_ref=math.radians(30.0), theta_hat=math.radians(30.0), omega_hat=0.0)
    i_eq = ctl._hold_current(math.radians(30.0))
    for k in (1, 2, 3, 4):
        ctl.u[f"i{k}"] = ctl.pattern[k - 1] * i_eq
    ctl.u_prev = i_eq
    return ctl


def test_held_reference_is_solved_exactly_and_matches_osqp() -> None:
    exact, iterative = settled_controller(1), settled_controller(0)
    for t in (1.0, 1.1, 1.2, 1.3):
        u_exact, u_osqp = exact.compute(t), iterative.compute(t)
        assert u_exact == pytest.approx(u_osqp, abs=1e-4)
    # No bound is active at rest: every step is solved exactly, the model factorised once.
    assert exact.exact_solves == 4 and exact.solves == 4
    assert iterative.exact_solves == 0 and iterative.solves == 4


def test_a_violated_bound_falls_back_to_osqp() -> None:
    ctl = settled_controller(1)
    ctl.compute(1.0)
    ctl.u["theta_hat"] = math.radians(10.0)  # far off: the unconstrained move exceeds the slew
    before = ctl.exact_solves
    u = ctl.compute(1.1)
    assert ctl.exact_solves == before
    assert abs(u - ctl.u_prev) <= ctl.params.du_max + 1e-12
    assert ctl.last_status == "solved"


class ResendingMpc(MpcController):
    """Re-sends the constraint matrix to OSQP on every step."""

    def _solve_osqp(self, key: object, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        self._osqp_key = None
        return super()._solve_osqp(key, q, lo, hi)


@pytest.mark.slow
def test_skipping_unchanged_constraint_matrix_keeps_the_loop_within_tolerance() -> None:
    # Re-sending the same values makes OSQP refactorise and restart its rho adaptation,
    # so the two are not bit-identical; they agree to OSQP's tolerance.
    from capsule_cosim.components import closed_loop

    cfg = paper_config("mpc_ekf_cam1", "0to30")
    ctl = dataclasses.replace(cfg.controller, exact_unconstrained=0)
    cfg = dataclasses.replace(cfg, controller=ctl)
    skipping = run_closed_loop(cfg, 8.0)
    saved = closed_loop.MpcController
    closed_loop.MpcController = ResendingMpc  # type: ignore[misc]
    try:
        resending = run_closed_loop(cfg, 8.0)
    finally:
        closed_loop.MpcController = saved  # type: ignore[misc]
    diff = np.max(np.abs(skipping["theta"] - resending["theta"]))
    assert math.degrees(diff) <= LOOP_TOLERANCE_DEG


@pytest.mark.slow
@pytest.mark.parametrize("strategy, maneuver", [("mpc_cam30", "90to30"), ("mpc_ekf_cam1", "0to30")])
def test_exact_shortcut_keeps_the_loop_within_tolerance(strategy: str, maneuver: str) -> None:
    from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG, settling_time

    runs = []
    for exact in (1, 0):
        cfg = paper_config(strategy, maneuver)
        ctl = dataclasses.replace(cfg.controller, exact_unconstrained=exact)
        runs.append(run_closed_loop(dataclasses.replace(cfg, controller=ctl), 20.0))
    diff = np.max(np.abs(runs[0]["theta"] - runs[1]["theta"]))
    assert math.degrees(diff) <= LOOP_TOLERANCE_DEG
    band = math.radians(SETTLING_BAND_DEG)
    times = [settling_time(r["time"], r["theta"], math.radians(30.0), band) for r in runs]
    assert times[0] is not None and times[0] == pytest.approx(times[1], abs=2e-3)


def test_kkt_factorisation_is_banded_and_refuses_a_singular_matrix() -> None:
    ctl = MpcController(MpcParams())
    # Reordered, the KKT matrix of the horizon is banded: a few stages wide at N_p = 20.
    n = ctl.kkt.n + ctl.kkt.n_eq
    assert ctl.kkt.bandwidth < n // 8
    with pytest.raises(RuntimeError, match="singular"):
        values = ctl._constraint_values(np.eye(3), np.zeros((3, 1)))
        ctl.kkt.factor(np.zeros_like(values))  # no constraint rows at all: E = 0


def test_a_singular_kkt_matrix_falls_back_to_osqp() -> None:
    # No weight at all: any admissible input is optimal, the KKT matrix is singular.
    ctl = MpcController(MpcParams(Q_theta=0.0, Q_omega=0.0, R=0.0, S=0.0))
    ctl.u.update(theta_ref=math.radians(30.0), theta_hat=math.radians(29.0), omega_hat=0.0)
    u = [ctl.compute(1.0 + 0.1 * k) for k in range(3)]
    assert ctl.exact_solves == 0 and ctl.solves == 3
    assert ctl._kkt_singular is not None and ctl.last_status == "solved"
    assert all(math.isfinite(v) and abs(v) <= ctl.params.u_max for v in u)
