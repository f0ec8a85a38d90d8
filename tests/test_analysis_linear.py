"""Linear analysis (capsule_cosim.harness.analysis): Jacobians, equilibria, python-control
objects, MPC gain, the lifted period, and the lifted loop model against the nonlinear
blocks in the linear regime."""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest

from capsule_cosim.components.closed_loop import build_blocks, paper_config, step_loop
from capsule_cosim.components.controllers import MpcController
from capsule_cosim.components.dynamics import actuated_jacobian, actuated_rhs
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.harness import analysis as an
from capsule_cosim.harness.master import TimeError

THETAS_DEG = (2.5, 10.0, 20.0, 30.0, 37.5, 55.0, 70.0, 85.0)


@pytest.mark.parametrize("mode", an.MODES)
def test_jacobian_matches_finite_differences(mode: str) -> None:
    model = an.plant_model(mode)
    for deg in THETAS_DEG:
        x, u = an.equilibrium(model, math.radians(deg))
        if not math.isfinite(u):
            continue
        for dx in (np.zeros(3), np.array([0.01, 0.3, 0.05])):  # at and off equilibrium
            A, B = actuated_jacobian(x + dx, model)
            Af, Bf = an.finite_difference_jacobian(model, x + dx, u)
            scale = np.max(np.abs(A))
            np.testing.assert_allclose(A, Af, atol=1e-5 * scale)
            np.testing.assert_allclose(B, Bf, rtol=1e-6)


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
    if math.isfinite(op.wn):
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
    gm, pm, _, _ = control.margin(L)
    m = an.loop_margins(lf)
    assert m.gain_margin == pytest.approx(gm) and m.phase_margin_deg == pytest.approx(pm)


def test_lifted_period_is_the_least_common_multiple_of_the_clocks_and_the_step() -> None:
    assert an.lifted_period([10.0, 30.0, 5.0, 100.0, 50.0], 1e-3) == 0.2
    assert an.lifted_period([12.5, 3.0], 1e-3) == 2.0  # lcm(2/25 s, 1/3 s)
    assert an.lifted_period([3.0], 0.25) == 1.0  # 1/3 s is not a multiple of the step
    with pytest.raises(TimeError):
        an.lifted_period([math.pi], 1e-3)


def _set_controller(ctl: MpcController, x: np.ndarray, u_prev: float, ref: float) -> None:
    ctl.reset()
    ctl.u_prev = u_prev
    ctl.u["theta_hat"], ctl.u["omega_hat"], ctl.u["theta_ref"] = x[0], x[1], ref
    for k in range(4):
        ctl.u[f"i{k + 1}"] = ctl.pattern[k] * x[2]


def test_unconstrained_mpc_matches_osqp() -> None:
    mpc = MpcParams()
    ctl = MpcController(mpc)
    th0 = math.radians(30.0)
    x0, u0 = an.equilibrium(ctl.model, th0)
    for dx, du in ((np.zeros(3), 0.0), (np.array([0.01, 0.05, 0.02]), 0.01)):
        _set_controller(ctl, x0 + dx, u0 + du, th0)
        u_osqp = ctl.compute(0.0)
        u_closed = an.mpc_unconstrained_input(ctl.model, x0 + dx, u0 + du, th0, mpc)
        assert u_osqp == pytest.approx(u_closed, abs=2e-5)
    # the linear feedback used by the loop model = the controller's local slope
    fb = an.mpc_feedback(mpc, th0)
    xs, us = an.equilibrium(ctl.model, fb.theta_op)
    for k, eps in enumerate((1e-3, 1e-2, 1e-3)):
        d = np.zeros(3)
        d[k] = eps
        _set_controller(ctl, xs + d, us, th0)
        up = ctl.compute(0.0)
        _set_controller(ctl, xs - d, us, th0)
        dn = ctl.compute(0.0)
        assert -(up - dn) / (2 * eps) == pytest.approx(fb.K[0, k], rel=2e-2, abs=1e-4)
    # the condensed LTI gain is close to the re-linearising one
    np.testing.assert_allclose(fb.K_lti, fb.K, rtol=0.1, atol=1e-3)


def _nonlinear_from_operating_point(
    strategy: str, dtheta: float, stop: float
) -> tuple[np.ndarray, float]:
    """Run the plain blocks (run_closed_loop's order) from the MPC's fixed point, noise off."""
    cfg = paper_config(strategy, "0to30")
    fb = an.mpc_feedback(cfg.controller, cfg.theta_ref)  # type: ignore[arg-type]
    th_op = fb.theta_op
    est = dataclasses.replace(cfg.estimator, theta0=th_op)
    cfg = dataclasses.replace(
        cfg,
        plant=dataclasses.replace(cfg.plant, theta0=th_op + dtheta),
        camera=dataclasses.replace(cfg.camera, noise=0.0),
        imu=dataclasses.replace(
            cfg.imu, gyro_noise=0.0, acc_noise=0.0, gyro_bias0=0.0, gyro_bias_walk=0.0
        ),
        estimator=est,
        controller=dataclasses.replace(cfg.controller, control_start_s=0.0),
    )
    b = build_blocks(cfg)
    plant, drv, ctl = (b[k] for k in ("plant", "driver", "controller"))
    _, u_op = an.equilibrium(an.plant_model(), th_op)
    drv.i = [p * u_op for p in ctl.pattern]  # type: ignore[attr-defined]
    for k in range(4):
        drv.y[f"i{k + 1}"] = drv.i[k]  # type: ignore[attr-defined]
    ctl.command = ctl.u_prev = u_op  # type: ignore[attr-defined]
    plant._publish(tuple(drv.i))  # type: ignore[attr-defined]
    ctl.u["theta_ref"] = cfg.theta_ref
    h = 1e-3
    n = round(stop / h)
    theta = np.empty(n + 1)
    theta[0] = plant.y["theta"]
    for k in range(n):
        step_loop(b, k * h, h)
        theta[k + 1] = plant.y["theta"]
    return theta - th_op, th_op


@pytest.mark.parametrize(
    ("strategy", "stop"), [("mpc_cam30", 2.0), ("mpc_cam5", 4.0), ("mpc_ekf_cam1", 4.0)]
)
def test_lifted_model_reproduces_the_nonlinear_loop_in_the_linear_regime(
    strategy: str, stop: float
) -> None:
    """The linear periodic model and the nonlinear blocks, same 1 ms grid, tiny perturbation."""
    dtheta = math.radians(1e-3)
    nl, _ = _nonlinear_from_operating_point(strategy, dtheta, stop)
    case = an.paper_case(strategy)
    case = dataclasses.replace(case, mpc=dataclasses.replace(case.mpc, control_start_s=0.0))
    _, lin, _ = an.linear_response(case, {"theta": dtheta}, stop)
    scale = max(np.max(np.abs(nl)), np.max(np.abs(lin)))
    assert np.max(np.abs(nl - lin)) < 0.05 * scale
