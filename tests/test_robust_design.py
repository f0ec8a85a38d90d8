"""The pieces of the robust loop against closed forms: low-pass, jitter, governor, gate, d."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from capsule_cosim.components.base import JitteredClock
from capsule_cosim.components.controllers import MpcController
from capsule_cosim.components.dynamics import holding_pattern
from capsule_cosim.components.estimators import Ekf
from capsule_cosim.components.filters import FeedbackFilter
from capsule_cosim.components.parameters import EkfParams, G, MpcParams


@pytest.mark.parametrize("dt", [0.02, 0.005, 1 / 30])
def test_low_pass_step_response_is_the_closed_form(dt: float) -> None:
    """y = 1 - (1 + w t) e^-wt and y' = w^2 t e^-wt for a unit step, at any sample rate."""
    f = FeedbackFilter(1.0)
    w = 2 * math.pi
    f.update(0.0, 0.0)
    f.update(1.0, 0.0)  # the step at t = 0, held from now on
    for k in range(1, round(2.0 / dt)):
        t = k * dt
        y, dy = f.update(1.0, t)
        assert y == pytest.approx(1 - (1 + w * t) * math.exp(-w * t), abs=1e-12)
        assert dy == pytest.approx(w * w * t * math.exp(-w * t), abs=1e-10)


def test_low_pass_attenuates_the_pitch_mode() -> None:
    """|H(j w)| = 1 / (1 + (f/fc)^2) for the critically damped pair: 5.3 Hz over 28x at 1 Hz."""
    f = FeedbackFilter(1.0)
    dt, fm = 1 / 50, 5.3
    ys = [f.update(math.sin(2 * math.pi * fm * k * dt), k * dt)[0] for k in range(2000)]
    amp = (max(ys[1000:]) - min(ys[1000:])) / 2
    assert amp == pytest.approx(1 / (1 + fm**2), rel=0.1)


def _steady_amplitude(f: FeedbackFilter, freq: float, dt: float = 1 / 50) -> float:
    ys = [f.update(math.sin(2 * math.pi * freq * k * dt), k * dt)[0] for k in range(4000)]
    return (max(ys[2000:]) - min(ys[2000:])) / 2


def test_notch_removes_its_centre_and_passes_the_slow_loop() -> None:
    """|H| = |w_n^2 - w^2| / |w_n^2 - w^2 + 2j zeta_n w_n w| times the low-pass's
    1 / (1 + (f/fc)^2): nothing at the centre, and unit gain at rest."""
    fn, zn = 2.4, 0.5
    for freq in (fn, 1.2, 4.8):
        notch = abs(fn**2 - freq**2) / abs(complex(fn**2 - freq**2, 2 * zn * fn * freq))
        expected = notch / (1 + freq**2)
        assert _steady_amplitude(FeedbackFilter(1.0, fn, zn), freq) == pytest.approx(
            expected, rel=0.05, abs=2e-3
        )
    f = FeedbackFilter(1.0, fn, zn)
    f.reset(0.3, 0.0, 0.0)  # at rest under a held input, the state stays put
    assert f.update(0.3, 0.0) == (0.3, 0.0)
    assert f.update(0.3, 1.0) == pytest.approx((0.3, 0.0), abs=1e-12)


def test_notch_default_is_the_pitch_mode_at_the_paper_target() -> None:
    """FeedbackFilterParams.notch_hz is pitch_mode_hz at 30 deg on the diagonal pair, and
    retarget moves it to the mode of the new target."""
    from capsule_cosim.components.closed_loop import operating_mode_hz, paper_config, retarget

    assert EkfParams().notch_hz == pytest.approx(
        operating_mode_hz(MpcParams(), math.radians(30.0)), abs=5e-3
    )
    cfg = retarget(paper_config("mpc_cam30", "0to30"), math.radians(10.0))
    assert cfg.estimator.notch_hz == pytest.approx(2.363, abs=1e-3)  # 14.8 rad/s at 10 deg
    off = paper_config("mpc_cam30", "0to30")
    off = dataclasses.replace(off, estimator=dataclasses.replace(off.estimator, notch_hz=0.0))
    assert retarget(off, math.radians(10.0)).estimator.notch_hz == 0.0


def test_jittered_periods_are_uniform_in_the_band_and_seeded() -> None:
    a, b = JitteredClock(10.0, 0.05, seed=3), JitteredClock(10.0, 0.05, seed=3)
    ta = np.array([a.instant(k) for k in range(2000)])
    periods = np.diff(ta)
    assert periods.min() >= 0.1 and periods.max() <= 0.15
    assert periods.mean() == pytest.approx(0.125, abs=2e-3)
    assert list(ta[:50]) == [b.instant(k) for k in range(50)]
    assert [JitteredClock(10.0, 0.05, seed=4).instant(k) for k in range(5)] != list(ta[:5])


def _mpc(**kw: float) -> MpcController:
    c = MpcController(MpcParams(**kw))  # type: ignore[arg-type]
    c.u.update(theta_ref=math.radians(30), theta_hat=0.0, omega_hat=0.0)
    for k in range(1, 5):
        c.u[f"i{k}"] = 0.0
    return c


def test_governor_waits_for_the_current_then_ramps_within_the_lead() -> None:
    """From 0 A the ramp waits ceil(i_lift / du_max) steps, then moves at ref_rate, but
    never more than ref_lead ahead of an estimate that stays on the stop."""
    c = _mpc()
    p = c.params
    wait = math.ceil(c._hold_current(0.0) / p.du_max) * c.ts
    seen = []
    for k in range(40):
        c.reference(1.0 + k * c.ts)
        seen.append(c.ref_now)
    steps_waiting = round(wait / c.ts)
    assert seen[:steps_waiting] == [0.0] * steps_waiting
    assert seen[steps_waiting] == pytest.approx(p.ref_rate * c.ts)
    assert max(seen) == pytest.approx(p.ref_lead)


def test_governor_horizon_extrapolates_at_the_rate_up_to_the_target() -> None:
    c = _mpc(ref_lead=0.0)
    c.u["i1"] = c.u["i3"] = c._hold_current(0.0)  # the lift-off current flows: no wait
    r = np.atleast_1d(c.reference(1.0))
    lead = c.delay_s + c.ts * np.arange(1, c.params.N_p + 1)
    assert np.allclose(r, np.minimum(c.params.ref_rate * lead, math.radians(30)))


def test_disturbance_estimate_converges_to_the_missing_current() -> None:
    """At rest at 25 deg with 0.05 A more than the model needs, d -> 0.05 A."""
    c = _mpc()
    th = math.radians(25.0)
    need = c._hold_current(th) + 0.05
    for _ in range(200):
        c._observe_disturbance(th, 0.0, need)
    assert c.d_hat == pytest.approx(0.05, abs=1e-6)


def test_ekf_gates_an_outlier_and_accepts_a_persistent_innovation() -> None:
    ekf = Ekf(EkfParams(feedback_cutoff_hz=0.0, theta0=0.0))
    ekf.u.update(gyro=0.0, acc_x=0.0, acc_z=G, imu_sample=1.0, theta_cam=0.0, frame=0.0)
    t = 0.0
    for _ in range(50):
        ekf.do_step(t, 0.02)
        t += 0.02
        ekf.u["imu_sample"] += 1.0  # a new IMU sample every period
    before = ekf.y["theta_hat"]
    ekf.u.update(acc_x=G, acc_z=0.0)  # one sample claiming upright: an outlier
    ekf.do_step(t, 0.02)
    t += 0.02
    assert ekf.y["theta_hat"] == pytest.approx(before, abs=1e-6)
    for _ in range(ekf.params.gate_run + 20):
        ekf.u["imu_sample"] += 1.0
        ekf.do_step(t, 0.02)
        t += 0.02
    assert ekf.y["theta_hat"] > math.radians(10.0)  # it persisted, so it counts


def test_holding_pattern_blends_continuously_beyond_the_pairs_reach() -> None:
    """Within reach the diagonal pair; beyond it (1, s, 1, s) holds the target at exactly
    the limit, with s growing from 0 at the reach; s = 1 is the vertical pattern."""
    from capsule_cosim.components.dynamics import PitchModel, holding_pattern
    from capsule_cosim.components.parameters import DIAGONAL, PlantParams

    diag = PitchModel.from_params(PlantParams())
    limit = 0.9
    assert holding_pattern(diag, math.radians(30.0), limit) == DIAGONAL
    shares = []
    for deg in (35.0, 40.0, 50.0):
        p = holding_pattern(diag, math.radians(deg), limit)
        assert p[0] == p[2] == 1.0 and p[1] == p[3] and 0.0 < p[1] < 1.0
        blended = dataclasses.replace(diag, pattern=p)
        assert blended.equilibrium_current(math.radians(deg)) == pytest.approx(limit, rel=1e-9)
        shares.append(p[1])
    assert shares == sorted(shares)
    # the reach: where the pair alone needs the limit; just beyond it the share is small
    reach = next(
        d / 100
        for d in range(3000, 4000)
        if diag.equilibrium_current(math.radians(d / 100)) > limit
    )
    assert holding_pattern(diag, math.radians(reach + 0.05), limit)[1] < 0.005


def test_the_mpc_flies_a_plan_from_above_the_target_with_the_targets_pattern() -> None:
    """An estimate at rest at 89 deg starts the plan there; the pattern is the target's
    (the pair for 30 deg), not the blend that would hold 89 deg (a saddle); for a target
    beyond the pair's reach, the blend that holds the target."""
    from capsule_cosim.components.parameters import DIAGONAL

    c = _mpc()
    c.u.update(theta_hat=math.radians(89.0))
    c.compute(1.0)
    assert c.ref_now == pytest.approx(math.radians(89.0))
    assert c.pattern == DIAGONAL
    high = _mpc()
    high.u.update(theta_ref=math.radians(40.0), theta_hat=math.radians(89.0))
    high.compute(1.0)
    limit = high.params.reach_fraction * high.params.u_max
    assert high.pattern == holding_pattern(high.models[DIAGONAL], math.radians(40.0), limit)
    assert 0.0 < high.pattern[1] < 1.0


def test_mpc_design_is_stated_per_design_period_and_rescaled_to_the_rate() -> None:
    """At T_s = T_d the values stand; at k = T_s / T_d the horizon in seconds, the weight
    per second and the slew rate in A/s are kept."""
    base = MpcParams(Q_omega=0.1)  # a rate weight too, so that its scaling shows
    same = base.per_step()
    assert same.design_period_s == 0.0
    assert dataclasses.replace(same, design_period_s=base.design_period_s) == base
    slow = dataclasses.replace(base, rate_hz=5.0).per_step()  # k = 2
    assert slow.N_p == 10 and slow.N_p / 5.0 == base.N_p * base.design_period_s
    assert slow.Q_theta == pytest.approx(2 * base.Q_theta)
    assert slow.Q_omega == pytest.approx(2 * base.Q_omega)
    weights = (slow.R, slow.S)
    assert weights == pytest.approx((2 * base.R, base.S / 2))
    assert slow.du_max * 5.0 == pytest.approx(base.du_max / base.design_period_s)  # 0.5 A/s
    assert slow.per_step() == slow  # idempotent
    literal = dataclasses.replace(base, rate_hz=5.0, design_period_s=0.0)
    assert literal.per_step() == literal


@pytest.mark.parametrize("rate_hz", [6.0, 8.0, 10.0, 20.0])
def test_mpc_slews_at_one_rate_in_amperes_per_second(rate_hz: float) -> None:
    """Slewing to the holding current (an unfit estimate), the command moves by
    du_max T_s / T_d per step: 0.5 A/s at every rate."""
    p = MpcParams(rate_hz=rate_hz, ref_rate=0.0, disturbance_time_s=0.0)
    c = MpcController(p)
    c.u.update(theta_hat=math.radians(30.0), omega_hat=0.0, var_theta=2 * p.fallback_var)
    hold = c._hold_current(math.radians(30.0))
    c.u_prev = hold + 0.4
    ts = 1.0 / rate_hz
    cmds = [c.compute(k * ts) for k in range(4)]
    slew = p.du_max / p.design_period_s
    assert np.diff(cmds) == pytest.approx([-slew * ts] * 3, rel=1e-9)
    assert c.params.N_p == round(p.N_p * p.design_period_s * rate_hz)


def _fall_shown_late(replan_deg: float) -> MpcController:
    """An MPC whose plan starts at rest at 90 deg and whose estimate then falls past 60 deg."""
    c = _mpc(replan=math.radians(replan_deg))
    c.u.update(theta_hat=math.radians(90.0), omega_hat=0.0)
    c.reference(1.0)
    assert c.ref_now == pytest.approx(math.radians(90.0))
    c.u.update(theta_hat=math.radians(60.0), omega_hat=-3.0)
    c.reference(1.1)
    return c


def test_an_estimate_far_off_the_plan_voids_it() -> None:
    """The plan made at 90 deg is void once the estimate is 30 deg off it: the present
    current is held while the pitch moves, and the next plan starts at the estimate at
    rest."""
    c = _fall_shown_late(10.0)
    assert c.ref_now is None and c.waiting
    c.u.update(theta_hat=math.radians(2.0), omega_hat=0.0)
    c.reference(1.2)
    assert c.ref_now == pytest.approx(math.radians(2.0)) and not c.waiting


def test_without_replan_the_plan_is_kept() -> None:
    c = _fall_shown_late(0.0)
    assert c.ref_now is not None and c.ref_now > math.radians(85.0) and not c.waiting


def test_the_pattern_holds_the_linearisation_point_past_the_pairs_reach() -> None:
    """With the plan just below the pair's reach, the model is linearised one delay and one
    step ahead, past it: the pattern is the blend that holds that point, so that the model
    is consistent there (with the pair it would need more than u_max)."""
    from capsule_cosim.components.parameters import DIAGONAL

    c = _mpc()
    target = math.radians(45.0)
    c.u.update(theta_ref=target, theta_hat=math.radians(33.0), omega_hat=0.0)
    c.compute(1.0)  # plans from 33 deg at rest
    c.ref_now, c.ref_wait = math.radians(33.0), 0.0
    ahead = min(c.ref_now + c.params.ref_rate * (c.delay_s + c.ts), target)
    c.compute(1.1)
    limit = c.params.reach_fraction * c.params.u_max
    assert c.pattern == holding_pattern(c.models[DIAGONAL], ahead, limit)
    assert c.pattern != DIAGONAL


def test_holding_reach_is_where_the_current_or_the_stiffness_runs_out() -> None:
    """The pair at 1 A holds up to its equilibrium at 1 A (the current runs out); the
    blend at 0.9 A up to where the stiffness K changes sign (a saddle beyond)."""
    import dataclasses

    from capsule_cosim.components.dynamics import holding_reach, pitch_stiffness
    from capsule_cosim.components.parameters import DIAGONAL

    c = _mpc()
    pair = c.models[DIAGONAL]
    reach = holding_reach(pair, 1.0, False)
    step = math.radians(0.1)
    assert pair.equilibrium_current(reach) <= 1.0 < pair.equilibrium_current(reach + step)
    blend = holding_reach(pair, 0.9, True)
    beyond = blend + step
    m = dataclasses.replace(pair, pattern=holding_pattern(pair, beyond, 0.9))
    assert (
        pitch_stiffness(m, beyond)
        <= 0.0
        < pitch_stiffness(
            dataclasses.replace(pair, pattern=holding_pattern(pair, blend, 0.9)), blend
        )
    )
    assert reach < blend < math.radians(90.0)


def _single_coil_model(tau: object) -> object:
    """A pitch model whose coil 1 alone has the per-ampere moment ``tau(theta)`` (N m/A)."""
    from capsule_cosim.components.actuation import ActuationTable, TorqueMap
    from capsule_cosim.components.dynamics import PitchModel

    theta = np.radians(np.linspace(0.0, 90.0, 361))
    table = np.zeros((theta.size, 4))
    table[:, 0] = tau(theta)  # type: ignore[operator]
    zeros = np.zeros((theta.size, 4, 2))
    tm = TorqueMap(ActuationTable(theta, zeros, zeros, zeros, table))
    return PitchModel(I_p=2e-6, mgL=1e-3, alpha=1.0, c_theta=0.0, torque_map=tm)


def test_fold_current_is_the_top_of_the_rising_holding_current() -> None:
    """tau = c cos / (1 + sin 2 theta): i_eq = (m g L / c)(1 + sin 2 theta) rises to its
    fold 2 m g L / c at 45 deg; tau = c cos / (1 + theta): i_eq rises to the upper stop,
    no fold; a moment that vanishes at 45 deg: i_eq grows without bound, no fold."""
    from capsule_cosim.components.dynamics import fold_current

    c = 2e-3
    folded = _single_coil_model(lambda th: c * np.cos(th) / (1.0 + np.sin(2 * th)))
    assert fold_current(folded) == pytest.approx(2 * 1e-3 / c, rel=1e-6)  # type: ignore[arg-type]
    rising = _single_coil_model(lambda th: c * np.cos(th) / (1.0 + th))
    assert fold_current(rising) == math.inf  # type: ignore[arg-type]
    vanishing = _single_coil_model(lambda th: c * np.cos(2 * th))
    assert fold_current(vanishing) == math.inf  # type: ignore[arg-type]


def test_the_blended_reach_ends_where_u_max_passes_the_targets_fold() -> None:
    """Beyond the blended reach a command at u_max would leave the target's pattern
    without an equilibrium below the upper stop; the pair alone has no fold."""
    from capsule_cosim.components.dynamics import fold_current, holding_reach
    from capsule_cosim.components.parameters import DIAGONAL

    c = _mpc()
    pair, limit, u_max = c.models[DIAGONAL], c.limit, c.params.u_max
    reach, step = c.reach[1], math.radians(0.1)

    def fold_at(theta: float) -> float:
        return fold_current(dataclasses.replace(pair, pattern=holding_pattern(pair, theta, limit)))

    assert fold_at(reach) >= u_max > fold_at(reach + step)
    assert fold_current(pair) == math.inf
    static = holding_reach(pair, limit, True)  # stable within 0.9 A, whatever the command
    assert math.degrees(reach) == pytest.approx(71.8, abs=0.05)
    assert math.degrees(static) == pytest.approx(77.0, abs=0.05)


@pytest.mark.slow
def test_a_target_just_inside_the_reach_settles_and_one_past_it_is_refused() -> None:
    """71.5 deg (0.3 deg inside) settles from 0 deg within 20 s; 72 deg, held stably
    within 0.9 A but past the fold at 1 A, would end on the upper stop and is refused."""
    from capsule_cosim.components.closed_loop import paper_config, run_closed_loop
    from capsule_cosim.harness.run.metrics import settling_time

    out = run_closed_loop(paper_config("mpc_cam30", "0to30", theta_ref=math.radians(71.5)))
    ts = settling_time(out["time"], out["theta"], math.radians(71.5), math.radians(2.5), 1.0)
    assert ts is not None and ts < 19.0
    with pytest.raises(ValueError, match=r"theta_ref = 72\.00 deg .* only from 0\.0 to 71\.8"):
        run_closed_loop(paper_config("mpc_cam30", "0to30", theta_ref=math.radians(72.0)), 1.5)


def test_a_target_beyond_the_reach_stops_with_one_line() -> None:
    c = _mpc()
    c.u["theta_ref"] = c.reach[1] + math.radians(1.0)
    with pytest.raises(
        ValueError, match=r"theta_ref = .* deg at t = 1\.5.* beyond the coils' reach"
    ):
        c.compute(1.5)
    c.u["theta_ref"] = c.reach[1]
    assert math.isfinite(c.compute(1.6))


class _Scripted(MpcController):
    """An MPC whose commands are a fixed script: the schedule around them is under test."""

    def __init__(self, params: MpcParams, script: list[float]) -> None:
        super().__init__(params)
        self.script, self.n = script, 0

    def compute(self, t: float) -> float:
        self.n += 1
        return self.script[(self.n - 1) % len(self.script)]


@pytest.mark.parametrize(("rate_hz", "jitter_s"), [(6.0, 0.0), (10.0, 0.05)])
def test_a_ramped_command_runs_straight_from_one_command_to_the_next(
    rate_hz: float, jitter_s: float
) -> None:
    """Held, the coil command steps at each publication; ramped (``command_ramp``), it is
    the straight line through the commands, each reached when the next is published
    (one period after its own), within one communication step of the line's slope."""
    script = [0.3, 0.8, 0.5, 0.5, -0.2, 0.6]
    h, stop = 1e-3, 3.0
    outputs = {}
    for ramp in (0, 1):
        p = MpcParams(rate_hz=rate_hz, jitter_s=jitter_s, command_ramp=ramp)
        c = _Scripted(p, script)
        ends, u1 = [], []
        for k in range(round(stop / h)):
            c.do_step(k * h, h)
            ends.append((k + 1) * h)
            u1.append(c.y["u1"])
        outputs[ramp] = (np.array(ends), np.array(u1), c.clock)
    ends, held, clock = outputs[0]
    ramped = outputs[1][1]
    start = MpcParams().control_start_s
    on = ends >= start
    # the k-th command is computed at instant k and published one period later
    n = clock.k
    ready = np.array([clock.instant(k + 1) for k in range(n)])
    values = np.array([script[k % len(script)] for k in range(n)])
    # held: each command from the first communication point at or after its publication
    idx = np.searchsorted(ready, ends[on] + 1e-9, side="right") - 1
    assert held[on][idx >= 0] == pytest.approx(values[idx[idx >= 0]], abs=1e-12)
    assert np.max(np.abs(np.diff(held[on]))) == pytest.approx(0.8)  # -0.2 -> 0.6 at once
    # ramped: the line through (publication of command k + 1, command k)
    inside = (ends[on] >= ready[1]) & (ends[on] <= ready[-1])
    line = np.interp(ends[on][inside], ready[1:], values[:-1])
    slope = np.max(np.abs(np.diff(values)) / np.diff(ready))
    assert np.max(np.abs(ramped[on][inside] - line)) <= slope * h + 1e-12
    assert np.max(np.abs(np.diff(ramped[on]))) <= slope * h + 1e-12
