"""The MPC's solver path: the exact solves, OSQP, and their agreement.

The controller solves a step exactly through one KKT factorisation of its model when no
amplitude or slew bound is active, and by DAQP on the QP over its inputs when one is
(components/qp.py); OSQP solves what neither does. It re-sends OSQP's constraint
matrix only when the model changed. These tests hold the exact paths to the QP's
optimum and to OSQP's, and the closed loop, with each saving, to a stated tolerance.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from capsule_cosim.components.closed_loop import paper_config, run_closed_loop
from capsule_cosim.components.controllers import MpcController
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.components.qp import EqualityKkt, InputQp, SparseMpcQp, condense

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


def test_a_one_step_horizon_is_solved_as_osqp_solves_it() -> None:
    # N_p = 1 has no dynamics row with A_k (x_1 = A x_0 + B u_0 + d is the first row).
    commands = []
    for exact in (2, 0):
        ctl = MpcController(MpcParams(N_p=1, exact_solve=exact))
        ctl.u.update(theta_ref=math.radians(30.0), theta_hat=math.radians(10.0), omega_hat=0.0)
        commands.append(ctl.compute(1.0))
        assert ctl.last_status == "solved"
    assert commands[0] == pytest.approx(commands[1], abs=1e-4)
    assert 0.0 < commands[0] <= MpcParams().du_max + 1e-12  # a slew-limited first move


def test_kkt_refuses_to_solve_before_it_is_factorised() -> None:
    P_upper, q, A, n_eq, b = random_qp(4)
    with pytest.raises(RuntimeError, match="before factor"):
        EqualityKkt(P_upper, A, n_eq).solve(q, b)


def settled_controller(exact: int) -> MpcController:
    # replan 0: the plan is kept when the steps below move the estimate far off it (to
    # make a bound active)
    ctl = MpcController(MpcParams(exact_solve=exact, replan=0.0))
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


def mpc_qp(ctl: MpcController, A: np.ndarray, B: np.ndarray) -> tuple[sp.csc_matrix, sp.csc_matrix]:
    """The controller's sparse QP (upper P, full constraint matrix) for the model (A, B)."""
    A_csc = ctl.qp.constraints.copy()
    A_csc.data = ctl.qp.constraint_values(A, B)
    return ctl.qp.cost_upper, A_csc


STABLE_MODEL = (
    np.array([[0.98, 0.095, 0.004], [-0.35, 0.90, 0.08], [0.0, 0.0, 0.036]]),
    np.array([[0.0005], [0.012], [0.964]]),
)
"""A discretised pitch model of the kind the MPC builds (lightly damped mode, fast current)."""


@pytest.mark.parametrize("horizon", [1, 2, 3, 4, 7, 20, 33])
def test_condensed_states_equal_the_simulated_prediction(horizon: int) -> None:
    A, B = STABLE_MODEL
    Phi, Psi, Gamma = condense(A, B, horizon)
    rng = np.random.default_rng(horizon)
    x0, d, u = rng.normal(size=3), rng.normal(size=3), rng.normal(size=horizon)
    x, stacked = x0, []
    for j in range(horizon):
        x = A @ x + B[:, 0] * u[j] + d
        stacked.append(x)
    X = Phi @ x0 + Psi @ d + Gamma @ u
    assert np.allclose(X, np.concatenate(stacked), rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_input_qp_equals_osqp_on_the_sparse_qp_with_active_bounds(seed: int) -> None:
    ctl = MpcController(MpcParams())
    p, N, nx = ctl.params, ctl.params.N_p, 3
    A, B = STABLE_MODEL
    rng = np.random.default_rng(seed)
    x0, d = np.array([0.3, 0.0, 0.2]) + 0.1 * rng.normal(size=3), 0.01 * rng.normal(size=3)
    q = np.zeros(N * nx + N)
    q[0 : N * nx : nx] = -2.0 * p.Q_theta * (0.5 + 0.2 * rng.random())  # far off: bounds bind
    q[N * nx] = -2.0 * p.S * 0.2
    lo, hi = ctl.qp.lower.copy(), ctl.qp.upper.copy()
    eq = lo[: N * nx].reshape(N, nx)
    eq[0], eq[1:] = A @ x0 + d, d
    hi[: N * nx] = lo[: N * nx]
    lo[N * nx + N], hi[N * nx + N] = 0.2 - p.du_max, 0.2 + p.du_max
    ctl.input_qp.set_model("m", A, B)
    u, flag = ctl.input_qp.solve(x0, d, q, lo[N * nx :], hi[N * nx :])
    assert flag == 1 and u is not None
    P_upper, A_csc = mpc_qp(ctl, A, B)
    solver = osqp.OSQP()
    solver.setup(
        P_upper,
        q,
        A_csc,
        lo,
        hi,
        verbose=False,
        eps_abs=1e-10,
        eps_rel=1e-10,
        polishing=True,
        max_iter=200000,
    )
    res = solver.solve(raise_error=True)
    assert np.allclose(u, res.x[N * nx :], atol=1e-6)
    rows = np.concatenate([u, np.diff(u, prepend=0.0)])
    rows[N] = u[0]
    active = (rows >= hi[N * nx :] - 1e-9) | (rows <= lo[N * nx :] + 1e-9)
    assert active.any()  # the case tests what it claims: a bound binds


def test_input_qp_declines_a_singular_cost() -> None:
    ctl = MpcController(MpcParams(Q_theta=0.0, Q_omega=0.0, R=0.0, S=0.0))
    ctl.input_qp.set_model("m", *STABLE_MODEL)
    N = ctl.params.N_p
    u, flag = ctl.input_qp.solve(
        np.zeros(3), np.zeros(3), np.zeros(4 * N), -np.ones(2 * N), np.ones(2 * N)
    )
    assert ctl.input_qp.singular and u is None and flag == 0


def growing_model(rate: float) -> tuple[np.ndarray, np.ndarray]:
    """A model whose pitch grows by ``rate`` per step: badly conditioned H for rate >~ 3."""
    A = np.array([[rate, 0.1, 0.01], [0.0, rate, 0.1], [0.0, 0.0, 0.04]])
    return A, np.array([[0.0], [0.0], [1.0]])


def binding_problem() -> tuple[MpcController, np.ndarray, np.ndarray, np.ndarray]:
    """A controller, its input and slew bounds (lo, hi) and a cost q whose pitch
    reference lies far from any prediction, so that the bounds bind."""
    ctl = MpcController(MpcParams())
    N, nx = ctl.params.N_p, 3
    q = np.zeros(N * nx + N)
    q[0 : N * nx : nx] = -50.0
    return ctl, ctl.qp.lower[N * nx :].copy(), ctl.qp.upper[N * nx :].copy(), q


def test_input_qp_declines_an_answer_off_its_bounds_and_recovers() -> None:
    # DAQP reports an optimum off the bounds for a badly conditioned H; solved on the
    # same workspace, the next, well conditioned problem then came out off its bounds
    # too (J = -119.3 against the optimum's -99.9). Declined, the next starts afresh.
    ctl, lo, hi, q = binding_problem()
    nx = 3
    x0, d = np.array([0.1, 0.0, 0.0]), np.zeros(3)
    persistent = InputQp(ctl.qp.cost_upper, nx, ctl.qp.slew)
    answers = []
    for rate in (1.0, 3.0, 1.0):
        persistent.set_model(rate, *growing_model(rate))
        answers.append(persistent.solve(x0, d, q, lo, hi))
    assert answers[1] == (None, 0) and not persistent.singular
    fresh = InputQp(ctl.qp.cost_upper, nx, ctl.qp.slew)
    fresh.set_model(1.0, *growing_model(1.0))
    expected, flag = fresh.solve(x0, d, q, lo, hi)
    u, flag_after = answers[2]
    assert flag == flag_after == 1 and expected is not None and u is not None
    np.testing.assert_array_equal(u, expected)
    rows = np.concatenate([u, ctl.qp.slew @ u])
    assert np.all(rows <= hi + 1e-9) and np.all(rows >= lo - 1e-9)


def test_input_qp_sets_up_its_workspace_once_and_warm_starts_after() -> None:
    # The active set of one step starts the next: a successful step keeps the
    # workspace, and only a declined answer makes a new one.
    ctl, lo, hi, q = binding_problem()
    qp = InputQp(ctl.qp.cost_upper, 3, ctl.qp.slew)
    qp.set_model(1.0, *growing_model(1.0))
    calls: list[str] = []

    class Counted:
        """DAQP's workspace, with its set-ups and updates counted."""

        def __init__(self, model: object) -> None:
            self.model = model

        def __getattr__(self, name: str) -> object:
            if name in ("setup", "update"):
                calls.append(name)
            return getattr(self.model, name)

    workspace = qp._solver = Counted(qp._solver)  # type: ignore[assignment]
    for x_pitch in (0.1, 0.05, 0.0):
        u, flag = qp.solve(np.array([x_pitch, 0.0, 0.0]), np.zeros(3), q, lo, hi)
        assert flag == 1 and u is not None
    assert calls == ["setup", "update", "update"] and qp._solver is workspace


@pytest.mark.slow
@pytest.mark.parametrize("horizon", [8, 10])
def test_a_short_horizon_settles_from_90_deg(horizon: int) -> None:
    # The fall after the pre-actuation is linearised near 90 deg, where the pattern
    # barely acts and H is badly conditioned; before the declined answers, DAQP's
    # poisoned workspace held the current below the lift-off current for good.
    from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG, settling_time

    cfg = paper_config("mpc_cam30", "90to30")
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, N_p=horizon))
    run = run_closed_loop(cfg, 20.0)
    band = math.radians(SETTLING_BAND_DEG)
    t0 = cfg.controller.control_start_s
    t_settle = settling_time(run["time"], run["theta"], math.radians(30.0), band, t0)
    assert t_settle is not None and t_settle < 6.0


def test_input_qp_refuses_a_cost_with_state_input_terms() -> None:
    P = sp.triu(sp.csc_matrix(np.ones((8, 8)) + 8 * np.eye(8)), format="csc")
    with pytest.raises(ValueError, match="cross terms"):
        InputQp(P, 3, np.eye(2))


def test_a_violated_bound_is_solved_exactly_by_daqp_as_osqp_solves_it() -> None:
    exact, iterative = settled_controller(2), settled_controller(0)
    calls = []
    exact.solver = type(
        "Spy",
        (),
        {"update": lambda *a, **k: calls.append(1), "solve": lambda *a, **k: calls.append(1)},
    )()
    for t, pitch in ((1.0, 30.0), (1.1, 10.0), (1.2, 12.0), (1.3, 50.0)):
        for c in (exact, iterative):
            c.u["theta_hat"] = math.radians(pitch)
        u_exact, u_osqp = exact.compute(t), iterative.compute(t)
        assert type(u_exact) is float and u_exact == pytest.approx(u_osqp, abs=2e-5)
    assert exact.active_set_solves == 3 and exact.exact_solves == 4 and calls == []
    assert exact.last_status == "solved"


def test_a_failed_daqp_solve_falls_back_to_osqp() -> None:
    ctl = settled_controller(2)
    ctl.compute(1.0)
    ctl.input_qp._solver.settings = {"iter_limit": 0}  # DAQP gives up at once
    ctl.u["theta_hat"] = math.radians(10.0)
    solves = ctl.solves
    u = ctl.compute(1.1)
    assert ctl.active_set_solves == 0 and ctl.exact_solves == 1 and ctl.solves == solves + 1
    assert abs(u - ctl.u_prev) <= ctl.params.du_max + 1e-12 and ctl.last_status == "solved"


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

    def _solve_osqp(self, *args: Any) -> float:
        self._osqp_key = None  # as if the model had changed
        return super()._solve_osqp(*args)


@pytest.mark.slow
def test_skipping_unchanged_constraint_matrix_keeps_the_loop_within_tolerance() -> None:
    # Re-sending the same values makes OSQP refactorise and restart its rho adaptation,
    # so the two are not bit-identical; they agree to OSQP's tolerance.
    from capsule_cosim.components import closed_loop

    cfg = paper_config("mpc_ekf_cam1", "0to30")
    ctl = dataclasses.replace(cfg.controller, exact_solve=0)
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
    for exact in (0, 1, 2):  # OSQP alone; the KKT then OSQP; the KKT then DAQP
        cfg = paper_config(strategy, maneuver)
        ctl = dataclasses.replace(cfg.controller, exact_solve=exact)
        runs.append(run_closed_loop(dataclasses.replace(cfg, controller=ctl), 20.0))
    band = math.radians(SETTLING_BAND_DEG)
    times = [settling_time(r["time"], r["theta"], math.radians(30.0), band) for r in runs]
    assert times[0] is not None
    for run, t_settle in zip(runs[1:], times[1:], strict=True):
        diff = np.max(np.abs(run["theta"] - runs[0]["theta"]))
        assert math.degrees(diff) <= LOOP_TOLERANCE_DEG
        assert t_settle == pytest.approx(times[0], abs=2e-3)


def test_kkt_factorisation_is_banded_and_refuses_a_singular_matrix() -> None:
    ctl = MpcController(MpcParams())
    # Reordered, the KKT matrix of the horizon is banded: a few stages wide at N_p = 20.
    n = ctl.kkt.n + ctl.kkt.n_eq
    assert ctl.kkt.bandwidth < n // 8
    values = ctl.qp.constraint_values(np.eye(3), np.zeros((3, 1)))
    with pytest.raises(RuntimeError, match="singular"):
        ctl.kkt.factor(np.zeros_like(values))  # no constraint rows at all: E = 0


def test_a_singular_kkt_matrix_falls_back_to_osqp() -> None:
    # No weight at all: any admissible input is optimal, the KKT matrix is singular.
    ctl = MpcController(MpcParams(Q_theta=0.0, Q_omega=0.0, R=0.0, S=0.0))
    ctl.u.update(theta_ref=math.radians(30.0), theta_hat=math.radians(29.0), omega_hat=0.0)
    u = [ctl.compute(1.0 + 0.1 * k) for k in range(3)]
    assert ctl.exact_solves == 0 and ctl.solves == 3
    assert ctl._kkt_singular is not None and ctl.last_status == "solved"
    assert all(math.isfinite(v) and abs(v) <= ctl.params.u_max for v in u)


def test_input_qp_after_a_new_model_equals_a_fresh_one() -> None:
    """A workspace updated with a new model (H, f, bounds) solves as one set up for it."""
    ctl, fresh = MpcController(MpcParams()), MpcController(MpcParams())
    p, N, nx = ctl.params, ctl.params.N_p, 3
    A1, B1 = STABLE_MODEL
    A2, B2 = 0.97 * A1, 1.3 * B1
    x0, d = np.array([0.35, 0.1, 0.25]), np.array([0.0, 0.002, 0.0])
    q = np.zeros(N * nx + N)
    q[0 : N * nx : nx] = -2.0 * p.Q_theta * 0.6
    lo, hi = ctl.qp.lower[N * nx :].copy(), ctl.qp.upper[N * nx :].copy()
    lo[N], hi[N] = 0.25 - p.du_max, 0.25 + p.du_max
    ctl.input_qp.set_model("1", A1, B1)
    first, _ = ctl.input_qp.solve(x0, d, q, lo, hi)
    ctl.input_qp.set_model("2", A2, B2)
    updated, flag = ctl.input_qp.solve(x0, d, q, lo, hi)
    fresh.input_qp.set_model("2", A2, B2)
    direct, _ = fresh.input_qp.solve(x0, d, q, lo, hi)
    assert flag == 1 and first is not None and updated is not None and direct is not None
    assert np.allclose(updated, direct, rtol=0, atol=1e-9)
    assert not np.allclose(first, updated, atol=1e-6)  # the two models do differ


@pytest.mark.parametrize("seed", [0, 1])
def test_sparse_qp_rows_are_the_dynamics_the_amplitudes_and_the_slews(seed: int) -> None:
    rng = np.random.default_rng(seed)
    N, nx = 6, 3
    qp = SparseMpcQp(N, 1.0, 0.0, 0.1, 0.5, u_max=1.0, du_max=0.05)
    A, B = rng.normal(size=(nx, nx)), rng.normal(size=(nx, 1))
    x0, d, u = rng.normal(size=nx), rng.normal(size=nx), rng.uniform(-1, 1, size=N)
    xs, x = [], x0
    for j in range(N):  # x_j+1 = A x_j + B u_j + d
        x = A @ x + B[:, 0] * u[j] + d
        xs.append(x)
    M = qp.constraints.copy()
    M.data = qp.constraint_values(A, B)
    rows = M @ np.concatenate([*xs, u])
    dynamics = np.concatenate([A @ x0 + d, np.tile(d, N - 1)])
    np.testing.assert_allclose(rows[: N * nx], dynamics, atol=1e-12)
    np.testing.assert_array_equal(rows[N * nx : N * nx + N], u)
    np.testing.assert_allclose(rows[N * nx + N :], np.diff(u, prepend=0.0), atol=1e-15)
    # the bounds: slews of 0.04 A per step from u_prev = 0 hold, 0.06 A do not, nor 1.1 A
    steps = np.arange(N, dtype=float)
    assert qp.within_bounds(0.04 * steps, qp.lower, qp.upper)
    assert not qp.within_bounds(0.06 * steps, qp.lower, qp.upper)
    assert not qp.within_bounds(np.full(N, 1.1), qp.lower, qp.upper)
    # P: Q_theta on each pitch, R + S on each input change's diagonal
    P = qp.cost_upper.toarray()
    assert (
        P[0, 0] == 2.0
        and P[1, 1] == 0.0
        and P[N * nx, N * nx] == pytest.approx(2 * 0.1 + 2 * 0.5 * 2)
    )
