"""Linear analysis (capsule_cosim.harness.analysis): Jacobians, equilibria, python-control
objects, the MPC gain, the lifted period, the lifted loop model against the nonlinear
blocks in the linear regime, its delay and gain margins and the settling prediction."""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest

from capsule_cosim.components.closed_loop import LoopConfig, build_blocks, paper_config, step_loop
from capsule_cosim.components.controllers import MpcController
from capsule_cosim.components.dynamics import actuated_jacobian, actuated_rhs
from capsule_cosim.components.filters import FeedbackFilter
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.harness import analysis as an
from capsule_cosim.harness.master import TimeError

THETAS_DEG = (2.5, 10.0, 20.0, 30.0, 37.5, 55.0, 70.0, 85.0)


@pytest.mark.parametrize("mode", an.MODES)
def test_jacobian_matches_finite_differences(mode: str) -> None:
    model = an.plant_model(mode)
    checked = 0
    for deg in THETAS_DEG:
        x, u = an.equilibrium(model, math.radians(deg))
        if not math.isfinite(u):  # no current holds this pitch with the pattern
            continue
        checked += 1
        for dx in (np.zeros(3), np.array([0.01, 0.3, 0.05])):  # at and off equilibrium
            A, B = actuated_jacobian(x + dx, model)
            Af, Bf = an.finite_difference_jacobian(model, x + dx, u)
            scale = np.max(np.abs(A))
            np.testing.assert_allclose(A, Af, atol=1e-5 * scale)
            np.testing.assert_allclose(B, Bf, rtol=1e-6)
    assert checked >= len(THETAS_DEG) // 2


@pytest.mark.parametrize("mode", an.MODES)
def test_each_equilibrium_satisfies_static_balance(mode: str) -> None:
    points = an.operating_points(modes=(mode,))
    assert len(points) >= 10
    model = an.plant_model(mode)
    for p in points:
        np.testing.assert_allclose(
            model.pattern_tau(p.theta0) * p.i0, model.mgL * math.cos(p.theta0), atol=1e-12
        )
        f = actuated_rhs(0.0, np.array([p.theta0, 0.0, p.i0]), np.array([p.i0]), model)
        np.testing.assert_allclose(f, 0.0, atol=1e-9)
        assert p.within_limit == (abs(p.i0) <= 1.0)


def test_python_control_objects_and_linearize_cross_check() -> None:
    op = an.operating_point(math.radians(30.0), "diagonal")
    assert isinstance(op.sys, control.StateSpace) and op.sys.isctime()
    lin = control.linearize(an.nonlinear_system(an.plant_model()), [op.theta0, 0.0, op.i0], [op.i0])
    np.testing.assert_allclose(lin.A, op.sys.A, atol=1e-5 * np.max(np.abs(op.sys.A)))
    assert op.jacobian_error < 1e-4
    np.testing.assert_allclose(np.sort_complex(op.poles), np.sort_complex(op.sys.poles()))
    assert math.isfinite(op.wn)  # 30 deg is a stable equilibrium of the diagonal pair
    wn, _zeta, _ = op.sys.damp()
    assert np.min(np.abs(wn - op.wn)) < 1e-9 * op.wn
    assert op.controllable and op.observable_theta and op.observable_theta_omega
    row = op.row()
    for col in (
        "theta0_deg",
        "mode",
        "i0_a",
        "wn_rad_s",
        "zeta",
        "controllable",
        "observable_theta",
    ):
        assert col in row
    lf = an.lifted_loop(an.paper_case("mpc_cam30"))
    assert isinstance(lf.monodromy, control.StateSpace) and lf.monodromy.dt == pytest.approx(
        lf.period
    )
    L = an.loop_transfer(lf)
    assert isinstance(L, control.StateSpace) and L.dt == pytest.approx(1.0 / lf.case.mpc.rate_hz)
    gm, _, _, _ = control.margin(L)
    m = an.loop_margins(lf)
    assert m.gain_margin == pytest.approx(gm)  # the phase -180 deg at DC, |L(1)| = 0.91


def test_lti_margins_are_crossings_of_the_loop_itself() -> None:
    """The paper loop's |L| stays below 1 at every frequency: no gain crossover, so no
    phase margin (``control.margin`` finds spurious roots of its 33-order polynomial);
    the gain margin is 1 / |L(1)|, the phase being -180 deg at DC. On a loop of a few
    states the confirmed margins are ``control.margin``'s."""
    L = an.loop_transfer(an.lifted_loop(an.paper_case("mpc_cam30")))
    w = np.linspace(0.0, math.pi / L.dt, 4001)[:-1]
    assert np.max(np.abs(np.squeeze(L.frequency_response(w).complex))) < 0.95
    gm, pm, wcg, wcp = an.confirmed_margins(L)
    assert pm == math.inf and math.isnan(wcp)
    dc = complex(np.squeeze(L(1.0)))
    assert wcg == 0.0 and gm == pytest.approx(1.0 / abs(dc)) and dc.real < 0.0
    # 2 / (s + 1) under a ZOH at 50 ms: |L| = 1 at about sqrt(3) rad/s, and 4 / s (s + 2)
    for G in (control.tf([2.0], [1.0, 1.0]), control.tf([4.0], [1.0, 2.0, 0.0])):
        Ld = control.ss(control.sample_system(G, 0.05))
        expected = control.margin(Ld)
        np.testing.assert_allclose(an.confirmed_margins(Ld), expected, rtol=1e-8)
        assert abs(complex(np.squeeze(Ld(np.exp(1j * expected[3] * 0.05))))) == pytest.approx(1.0)


def test_every_state_of_the_lifted_loop_is_rewritten_without_a_notch() -> None:
    """Camera-only behind the low-pass alone (notch_hz 0): no stored signal keeps its
    basis row over the period (a slot never written adds an eigenvalue 1 and makes any
    loop look marginally unstable); at 30 deg the loop decays."""
    case = an.paper_case("mpc_cam30")
    case = dataclasses.replace(case, estimator=dataclasses.replace(case.estimator, notch_hz=0.0))
    lf = an.lifted_loop(case)
    Phi = lf.monodromy.A
    dead = [n for k, n in enumerate(lf.state_names) if np.array_equal(Phi[k], np.eye(len(Phi))[k])]
    assert dead == []
    assert lf.stable and lf.spectral_radius_per_sample < 0.999


def test_lifted_period_is_the_least_common_multiple_of_the_clocks_and_the_step() -> None:
    assert an.lifted_period([10.0, 30.0, 5.0, 100.0, 50.0], 1e-3) == 0.2
    assert an.lifted_period([12.5, 3.0], 1e-3) == 2.0  # lcm(2/25 s, 1/3 s)
    assert an.lifted_period([3.0], 0.25) == 1.0  # 1/3 s is not a multiple of the step
    with pytest.raises(TimeError):
        an.lifted_period([math.pi], 1e-3)


def _set_controller(ctl: MpcController, x: np.ndarray, u_prev: float, ref: float, d: float) -> None:
    """The controller at rest on its reference: the governed ramp has reached ``ref``."""
    ctl.reset()
    ctl.u_prev = u_prev
    ctl.u["theta_hat"], ctl.u["omega_hat"], ctl.u["theta_ref"] = x[0], x[1], ref
    for k in range(4):
        ctl.u[f"i{k + 1}"] = ctl.pattern[k] * x[2]
    ctl.ref_now, ctl.ref_t, ctl.ref_wait, ctl.waiting, ctl.d_hat = ref, 0.0, 0.0, False, d


def test_unconstrained_mpc_matches_osqp() -> None:
    mpc = MpcParams()
    ctl = MpcController(mpc)
    th0 = math.radians(30.0)
    x0, u0 = an.equilibrium(ctl.model, th0)
    for dx, du, d in (
        (np.zeros(3), 0.0, 0.0),
        (np.array([0.01, 0.05, 0.02]), 0.01, 0.03),
        (np.array([-0.02, 0.08, -0.01]), -0.01, -0.02),
    ):
        _set_controller(ctl, x0 + dx, u0 + du, th0, d)
        u_osqp = ctl.compute(0.0)
        # the controller updated d before solving: the closed form takes the updated value
        u_closed = an.mpc_unconstrained_input(ctl.model, x0 + dx, u0 + du, th0, mpc, ctl.d_hat)
        assert u_osqp == pytest.approx(u_closed, abs=5e-5)


def test_mpc_gain_at_the_reference_equilibrium() -> None:
    mpc = MpcParams()
    th0 = math.radians(30.0)
    fb = an.mpc_feedback(mpc, th0)
    # offset-free: the steady state is the reference, with no disturbance estimate
    assert fb.theta_op == pytest.approx(th0, abs=1e-9)
    assert fb.d_op == pytest.approx(0.0, abs=1e-12)
    # the finite-difference slope of the closed form equals the analytic condensed gain
    np.testing.assert_allclose(fb.K[0], fb.K_lti[0, :3], rtol=1e-5, atol=1e-9)
    assert fb.K_d == pytest.approx(fb.K_lti[0, 3], rel=1e-5)
    # the model is driven by u - d and R weighs u - i_eq - d: raising d and u_prev together
    # raises the command one for one
    assert fb.K_prev + fb.K_d == pytest.approx(-1.0, abs=1e-6)
    assert fb.d_gain == pytest.approx(min(fb.ts / mpc.disturbance_time_s, 1.0))
    eps = 1e-6
    slope = (
        an.hold_current(an.plant_model(), th0 + eps, 1.0)
        - an.hold_current(an.plant_model(), th0 - eps, 1.0)
    ) / (2 * eps)
    assert fb.i_eq_slope == pytest.approx(slope, rel=1e-6)


def test_the_fixed_point_without_the_input_target_is_offset_or_refused() -> None:
    # Without the input target the R u^2 term leaves an offset: a small R gives a
    # steady state below theta_ref; with the design's R there is none within the span,
    # and the analysis must say so rather than linearise at theta_ref.
    th0 = math.radians(30.0)
    small = dataclasses.replace(MpcParams(), input_target=0, R=0.1)
    assert math.radians(28.0) < an.mpc_fixed_point(small, th0) < th0 - math.radians(0.5)
    design_r = dataclasses.replace(MpcParams(), input_target=0)
    with pytest.raises(ValueError, match="holds the plant at no pitch within 5 deg"):
        an.mpc_fixed_point(design_r, th0)


def test_low_pass_step_matches_the_component() -> None:
    dt = 0.02
    A, b = an.low_pass_step(1.0, dt)
    lp = FeedbackFilter(1.0)
    lp.reset(0.1, -0.3, t=0.0)
    state, held = np.array([0.1, -0.3]), 0.1
    for k, x in enumerate((0.5, -0.2, 0.7, 0.0), start=1):
        y, dy = lp.update(x, k * dt)
        state, held = A @ state + b * held, x
        np.testing.assert_allclose([y, dy], state, rtol=1e-12, atol=1e-15)


class _ClosedFormMpc(MpcController):
    """The MPC with its QP solved in closed form (no constraints active, no solver
    tolerance): isolates the loop's structure from OSQP's 1e-5 A accuracy."""

    def compute(self, t: float) -> float:
        x0 = np.array([self.u["theta_hat"], self.u["omega_hat"], self.measured_current()])
        self._observe_disturbance(float(x0[0]), float(x0[1]), float(x0[2]))
        self.reference(t)
        ref = self.u["theta_ref"]
        self.u_prev = an.mpc_unconstrained_input(
            self.model, x0, self.u_prev, ref, self.params, self.d_hat
        )
        return self.u_prev


def _quiet_config(strategy: str, camera_latency: float, command_ramp: int = 0) -> LoopConfig:
    """The paper's 0 -> 30 deg loop with the noise off and control from t = 0."""
    cfg = paper_config(strategy, "0to30")
    cfg = dataclasses.replace(
        cfg, controller=dataclasses.replace(cfg.controller, command_ramp=command_ramp)
    )
    return dataclasses.replace(
        cfg,
        camera=dataclasses.replace(cfg.camera, noise=0.0, latency_s=camera_latency),
        imu=dataclasses.replace(
            cfg.imu, gyro_noise=0.0, acc_noise=0.0, gyro_bias0=0.0, gyro_bias_walk=0.0
        ),
        controller=dataclasses.replace(cfg.controller, control_start_s=0.0),
    )


def _nonlinear_from_steady_state(
    cfg: LoopConfig, dtheta: float, stop: float, closed_form: bool
) -> np.ndarray:
    """Run the plain blocks (run_closed_loop's order) from the loop's steady state with the
    plant displaced by ``dtheta`` (rad); the pitch deviation (rad) every 1 ms."""
    fb = an.mpc_feedback(cfg.controller, cfg.theta_ref)  # type: ignore[arg-type]
    cfg = dataclasses.replace(
        cfg,
        plant=dataclasses.replace(cfg.plant, theta0=fb.theta_op + dtheta),
        estimator=dataclasses.replace(cfg.estimator, theta0=fb.theta_op),
    )
    b = build_blocks(cfg)
    if closed_form:
        b["controller"] = _ClosedFormMpc(cfg.controller)  # type: ignore[arg-type]
    plant, drv, ctl = (b[k] for k in ("plant", "driver", "controller"))
    drv.i = [p * fb.u_op for p in ctl.pattern]  # type: ignore[attr-defined]
    for k in range(4):
        drv.y[f"i{k + 1}"] = drv.i[k]  # type: ignore[attr-defined]
    steady = np.array([fb.theta_op, 0.0, fb.u_op])
    _set_controller(ctl, steady, fb.u_op, cfg.theta_ref, fb.d_op)  # type: ignore[arg-type]
    ctl.command = fb.u_op  # type: ignore[attr-defined]
    plant.publish(tuple(drv.i))  # type: ignore[attr-defined]
    h = 1e-3
    n = round(stop / h)
    theta = np.empty(n + 1)
    theta[0] = plant.y["theta"]
    for k in range(n):
        step_loop(b, k * h, h)
        theta[k + 1] = plant.y["theta"]
    return theta - fb.theta_op


def _relative_gap(
    strategy: str, latency: float, dtheta_deg: float, closed_form: bool, command_ramp: int = 0
) -> float:
    stop = 4.0
    cfg = _quiet_config(strategy, latency, command_ramp)
    dtheta = math.radians(dtheta_deg)
    nl = _nonlinear_from_steady_state(cfg, dtheta, stop, closed_form)
    _, lin, _ = an.linear_response(an.LoopCase.from_loop_config(cfg), {"theta": dtheta}, stop)
    scale = max(np.max(np.abs(nl)), np.max(np.abs(lin)))
    return float(np.max(np.abs(nl - lin)) / scale)


@pytest.mark.parametrize(
    ("strategy", "latency"),
    [("mpc_cam30", 0.0), ("mpc_cam5", 0.0), ("mpc_ekf_cam1", 0.0), ("mpc_cam30", 0.033)],
)
def test_lifted_model_reproduces_the_nonlinear_loop_in_the_linear_regime(
    strategy: str, latency: float
) -> None:
    """The linear periodic model and the nonlinear blocks (OSQP), same 1 ms grid, from a
    0.01 deg displacement: within 2 % (OSQP's tolerance and the plant's curvature)."""
    assert _relative_gap(strategy, latency, 0.01, closed_form=False) < 0.02


@pytest.mark.parametrize("strategy", ["mpc_cam30", "mpc_ekf_cam1"])
def test_lifted_model_is_exact_in_the_linear_limit(strategy: str) -> None:
    """With the QP in closed form the gap shrinks with the displacement (the plant's
    curvature): the model has the loop's structure exactly."""
    small = _relative_gap(strategy, 0.0, 1e-3, closed_form=True)
    assert small < 2e-3
    assert _relative_gap(strategy, 0.0, 1e-2, closed_form=True) > 3.0 * small


def test_input_delay_equals_an_uncompensated_computation_delay() -> None:
    """An extra delay of whole steps at the plant input is the same loop as a longer
    computation delay that the MPC does not compensate."""
    base = an.paper_case("mpc_cam30")
    plain = dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, delay_compensation=0))
    longer = dataclasses.replace(plain, mpc=dataclasses.replace(plain.mpc, delay_s=0.1 + 0.047))
    rho = an.lifted_loop(plain, input_delay=0.047).spectral_radius
    assert rho == pytest.approx(an.lifted_loop(longer).spectral_radius, rel=1e-9)
    # a delay just off the grid is the grid's delay in the limit, from either side
    for tau in (0.047 - 1e-7, 0.047 + 1e-7):
        assert an.lifted_loop(plain, input_delay=tau).spectral_radius == pytest.approx(
            rho, abs=1e-5
        )


@pytest.mark.parametrize("strategy", ["mpc_cam30", "mpc_ekf_cam1"])
def test_paper_cases_keep_a_delay_margin_of_30_ms(strategy: str) -> None:
    case = an.paper_case(strategy)
    for path in an.DELAY_PATHS:
        assert an.delay_margin(case, path, max_delay_s=0.064) >= 0.03, path


def test_delay_margin_is_the_stability_boundary() -> None:
    """Just inside the margin the lifted loop is stable, just beyond it unstable."""
    case = an.paper_case("mpc_cam5")
    # the design's loop keeps any input delay up to 5 s; with a pitch-rate weight the
    # input margin is finite (2.4 s)
    assert an.delay_margin(case, "input", max_delay_s=5.12) == math.inf
    rated = dataclasses.replace(case, mpc=dataclasses.replace(case.mpc, Q_omega=0.1))
    tol = 5e-4
    m_in = an.delay_margin(rated, "input", max_delay_s=5.12, tol_s=tol)
    assert 0.0 < m_in < 5.12
    assert an.lifted_loop(rated, input_delay=m_in).stable
    assert not an.lifted_loop(rated, input_delay=m_in + 2 * tol).stable
    m_meas = an.delay_margin(case, "measurement", max_delay_s=5.12)
    assert m_meas == pytest.approx(round(m_meas / case.step) * case.step)
    assert an.lifted_loop(an.with_measurement_delay(case, m_meas)).stable
    assert not an.lifted_loop(an.with_measurement_delay(case, m_meas + case.step)).stable


def test_gain_range_is_the_stability_boundary() -> None:
    case = an.paper_case("mpc_cam30")
    k_low, k_high = an.lifted_gain_margin(case)
    assert k_low == 0.0  # the open loop at 30 deg is stable (lightly damped)
    assert 1.0 < k_high < 20.0
    assert an.lifted_loop(case, input_gain=k_high).stable
    assert not an.lifted_loop(case, input_gain=k_high + 2 * 19.0 / 2**12).stable


def test_settling_prediction_from_decay_rate_and_initial_deviation() -> None:
    case = an.paper_case("mpc_cam30")
    lf = an.lifted_loop(case)
    pred = an.predict_settling(case, lifted=lf)
    span = case.theta_ref - case.plant.theta0
    assert pred.decay_rate == pytest.approx(lf.decay_rate)
    assert pred.ramp_time == pytest.approx(span / case.mpc.ref_rate)
    np.testing.assert_allclose(
        pred.path_thetas, an.path_operating_points(case.plant.theta0, case.theta_ref, 2.5)
    )
    assert pred.path_thetas.size == 12
    dt = pred.ramp_time / pred.path_thetas.size
    assert pred.path_gain == pytest.approx(math.exp(-np.sum(pred.path_decay_rates) * dt))
    assert pred.initial_deviation == pytest.approx(case.mpc.ref_lead * pred.path_gain)
    e0, b = pred.initial_deviation, pred.band
    expected = pred.ramp_time + max(0.0, math.log(e0 / b)) / pred.decay_rate
    assert pred.settling_time == pytest.approx(expected)
    assert pred.settles_within(20.0, 1.0) == (1.0 + expected + 1.0 <= 20.0)
    # a step reference: the whole step is the initial deviation, no ramp
    step = dataclasses.replace(case, mpc=dataclasses.replace(case.mpc, ref_rate=0.0))
    ps = an.predict_settling(step)
    assert ps.ramp_time == 0.0 and ps.initial_deviation == pytest.approx(span)
    assert ps.settling_time == pytest.approx(math.log(span / b) / ps.decay_rate)


def test_an_unstable_loop_is_predicted_never_to_settle() -> None:
    # camera 30 Hz at 10 deg with a 6 Hz MPC: stable as designed, unstable with a
    # pitch-rate weight (the mode's phase is unknown to the loop, so the weight's damping
    # has the wrong sign there)
    cell = an.paper_case("mpc_cam30", theta_ref=math.radians(10.0))
    cell = dataclasses.replace(cell, mpc=dataclasses.replace(cell.mpc, rate_hz=6.0))
    case = dataclasses.replace(cell, mpc=dataclasses.replace(cell.mpc, Q_omega=0.1))
    assert an.lifted_loop(cell).stable
    assert not an.lifted_loop(case).stable
    pred = an.predict_settling(case)
    assert pred.settling_time == math.inf and not pred.settles_within(20.0, 1.0)
    assert math.isnan(an.delay_margin(case, "input"))


@pytest.mark.parametrize("strategy", ["mpc_cam30", "mpc_ekf_cam1"])
def test_lifted_model_of_a_ramped_command_is_exact_in_the_linear_limit(strategy: str) -> None:
    """With the command ramped between the MPC's instants (``command_ramp``) the linear
    model follows the blocks as closely as with the held command."""
    small = _relative_gap(strategy, 0.0, 1e-3, closed_form=True, command_ramp=1)
    assert small < 2e-3
    assert _relative_gap(strategy, 0.0, 1e-2, closed_form=True, command_ramp=1) > 3.0 * small
    # and the ramp is in the model: the held command's response differs by more than that
    cfg = _quiet_config(strategy, 0.0, 1)
    ramped = an.linear_response(an.LoopCase.from_loop_config(cfg), {"theta": 1e-5}, 4.0)[1]
    cfg = _quiet_config(strategy, 0.0, 0)
    held = an.linear_response(an.LoopCase.from_loop_config(cfg), {"theta": 1e-5}, 4.0)[1]
    assert np.max(np.abs(ramped - held)) > 10.0 * small * np.max(np.abs(held))
