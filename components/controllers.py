"""Pitch controllers for the controller slot: the MPC (paper III-B) and the on-off baseline.

Both have the interface and follow the schedule of :mod:`components.schedule`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import osqp

from .base import Port
from .dynamics import discretize_affine, holding_pattern, holding_reach
from .parameters import DIAGONAL, VERTICAL, DriverParams, MpcParams, OnOffParams
from .qp import EqualityKkt, InputQp, SparseMpcQp
from .schedule import (
    CONTROLLER_INPUTS,
    ScheduledController,
    controller_model,
)

MPC_HEALTH_INPUTS = (
    Port("var_theta", "rad2", "variance of the pitch estimate (unconnected: 0)"),
    Port("age", "s", "age of the estimate's data (unconnected: 0)"),
)
"""The estimate's health, on which the MPC falls back to a safe hold."""

PATTERN_CHOICES = {0: (DIAGONAL,), 1: (VERTICAL,), 2: (DIAGONAL, VERTICAL)}
"""``MpcParams.pattern`` -> the excitation patterns the MPC starts with and may reach
(with two, :meth:`MpcController.choose_pattern` blends from the first towards the
second as the planned pitch requires)."""


class OnOffController(ScheduledController):
    """On-off baseline (paper IV-B, case A): a fixed current on the diagonal pair.

    The current is ``params.current`` or, when that is negative, the static
    equilibrium current at the reference from the table,
    ``i_on = m g L cos(theta_ref) / (alpha tau_diag(theta_ref))``, clipped to the drivers' ``i_max`` (1 A).
    """

    params: OnOffParams

    def __init__(self, params: OnOffParams | None = None) -> None:
        super().__init__()
        self.params = params or OnOffParams()
        self.pattern = DIAGONAL
        self.model = controller_model(self.params, DIAGONAL, DriverParams().tau_c)
        self.i_max = DriverParams().i_max
        self.reach = (
            self.model.torque_map.theta_min,
            holding_reach(self.model, self.i_max, False),
        )
        self.reset()

    def reset(self) -> None:
        """Back to before control start. The command is published one period after its
        sample, whatever the communication step (the switching logic's cycle)."""
        self._init_schedule(self.params.rate_hz, -1.0)

    def check_start(self, t: float) -> None:
        """A target beyond the coils' reach stops the set-up (a fixed current has none)."""
        if self.params.current < 0.0:
            self.check_target(t, self.reach, self.i_max)

    def compute(self, t: float) -> float:
        p = self.params
        if p.current >= 0.0:
            return p.current
        self.check_target(t, self.reach, self.i_max)
        i0 = self.model.equilibrium_current(self.u["theta_ref"])
        return min(max(i0, 0.0), self.i_max) if math.isfinite(i0) else self.i_max


class MpcController(ScheduledController):
    """Constrained linear-time-varying MPC (paper III-B), solved exactly, OSQP as fallback.

    State ``x = [theta, omega, i]`` (i: the pattern current measured from the
    drivers), input ``u_cmd``. Each step, the model :func:`components.dynamics.actuated_rhs`
    is re-linearised at the current state and discretised with zero-order hold over
    T_s = 1/rate_hz: ``x_{j+1} = A_k x_j + B_k u_j + d_k``. The QP over
    ``z = [x_1..x_Np, u_0..u_Np-1]`` minimises the paper's

        J = sum_{j=1}^{Np} Q_theta (theta_j - theta_ref)^2 + Q_omega omega_j^2
            + sum_{j=0}^{Np-1} R u_j^2 + sum_{j=0}^{Np-2} S (u_j - u_{j-1})^2

    subject to the dynamics, ``|u_j| <= u_max`` and ``|u_j - u_{j-1}| <= du_max``,
    with ``Delta u_{k+j} = u_{k+j} - u_{k+j-1}`` as in the paper, so ``u_{-1}`` is the
    command in force and the first move is penalised too. The problem is set up once.
    Each step first solves the equality-constrained problem exactly
    (:class:`components.qp.EqualityKkt`, one factorisation per model); where that
    solution meets every bound it is the QP's optimum. Otherwise a bound is active
    and the QP over the inputs (:class:`components.qp.InputQp`, condensed once per
    model) is solved exactly by DAQP's dual active-set method, warm-started from the
    last active set (``exact_solve`` 2); OSQP solves a step DAQP fails on (or every
    step, ``exact_solve`` 0), warm-started, its constraint matrix sent again only
    when the model changed. A failed solve keeps the previous command (bounded,
    slew-feasible) and records the status in :attr:`last_status`.

    A target on the lower stop (within ``contact_tol``) is held by the stop: once the
    reference has reached it, the command falls to 0 A within the slew limit and no QP
    is solved (status ``"rest"``).

    Safe hold (:class:`components.faults.FallbackParams`): while ``var_theta`` exceeds
    ``fallback_var`` or ``age`` exceeds ``fallback_age_s``, the estimate is not fit for
    feedback and the MPC commands the feed-forward current that holds its last
    reference statically, ``i_eq(theta_r) + d`` (the input target at rest; the
    disturbance estimate d and the reference trajectory are frozen), reached within
    the slew limit. It resumes once both have stayed within their limits for
    ``recover_s``. Unconnected, both inputs read 0 and the hold never engages.
    """

    INPUTS = CONTROLLER_INPUTS + MPC_HEALTH_INPUTS
    params: MpcParams

    def __init__(self, params: MpcParams | None = None) -> None:
        super().__init__()
        self.params = (params or MpcParams()).per_step()  # per step of 1/rate_hz
        p = self.params
        patterns = PATTERN_CHOICES[p.pattern]
        self.models = {pat: controller_model(p, pat, p.tau_c) for pat in patterns}
        self.pattern = patterns[0]
        self.model = self.models[self.pattern]
        self.blended = len(patterns) > 1
        self.ts = 1.0 / p.rate_hz
        tm = self.model.torque_map
        self.contact = (tm.theta_min, tm.theta_max, p.contact_tol)
        self.limit = p.reach_fraction * p.u_max if self.blended else p.u_max
        """The largest holding current of a pattern, A."""
        self.authority = p.u_max if self.blended else None
        """The command the blended patterns must keep their equilibria up to, A."""
        self.reach = (
            tm.theta_min,
            holding_reach(self.model, self.limit, self.blended, self.authority or 0.0),
        )
        """The targets the patterns hold stably within ``limit`` (and, blended, keep an
        equilibrium at every command up to ``u_max``), rad."""
        self._steps = np.arange(1, p.N_p + 1, dtype=float)
        # The last discretisation and constraint values: with the QP linearised at the
        # reference equilibrium, the delay and the step share one point, and a held
        # reference repeats it from step to step (same inputs, same bits: reused).
        self._zoh: dict[tuple[bytes, float, float, tuple[float, ...]], tuple[np.ndarray, ...]] = {}
        self._ax: tuple[object, np.ndarray] = (None, np.zeros(0))
        """(model key, constraint values) of the last model sent to OSQP or the KKT."""
        self._osqp_key: object = None
        self._kkt_key: object = None
        self._kkt_singular: object = None
        self.exact_solves = 0
        self.active_set_solves = 0
        """Of the exact solves, those with an active bound (by DAQP)."""
        self._build_qp()
        self.reset()

    def reset(self) -> None:
        """Back to before control start; the OSQP workspace is kept (set up once)."""
        p = self.params
        self._init_schedule(p.rate_hz, p.delay_s, p.jitter_s)
        self.u_prev = 0.0
        first = PATTERN_CHOICES[p.pattern][0]
        self.pattern, self.model = first, self.models[first]
        self.ref_now: float | None = None
        self.ref_t = 0.0
        self.ref_wait = 0.0
        self.waiting = False
        self.d_hat = 0.0
        self.last_status = "not run"
        self.solves = 0
        self.failures = 0
        self.holding = False
        self.holds = 0
        self.healthy_t: float | None = None

    # --- QP structure -------------------------------------------------------------
    def _build_qp(self) -> None:
        """The sparse QP and its three solvers, set up once: the banded KKT solve, the QP
        over the inputs (DAQP) and OSQP."""
        p = self.params
        qp = self.qp = SparseMpcQp(p.N_p, p.Q_theta, p.Q_omega, p.R, p.S, p.u_max, p.du_max)
        self.kkt = EqualityKkt(qp.cost_upper, qp.constraints, qp.n_eq)
        self.input_qp = InputQp(qp.cost_upper, qp.n_x, qp.slew)
        self.solver = osqp.OSQP()
        self.solver.setup(
            qp.cost_upper,
            qp.q,
            qp.constraints,
            qp.lower,
            qp.upper,
            verbose=False,
            warm_starting=True,
            polishing=False,
            max_iter=p.max_iter,
            eps_abs=1e-5,
            eps_rel=1e-5,
            # The QP cannot be infeasible (u_j = u_prev is always admissible); OSQP's
            # default certificate tolerance flagged badly scaled steps as infeasible.
            eps_prim_inf=1e-9,
            eps_dual_inf=1e-9,
        )

    # --- one control step ---------------------------------------------------------
    def _discretize(
        self, at: np.ndarray, u_lin: float, ts: float
    ) -> tuple[tuple[bytes, float, float, tuple[float, ...]], tuple[np.ndarray, ...]]:
        """(key, :func:`components.dynamics.discretize_affine` of the model); the last
        step's discretisations (over the delay and over T_s) are reused."""
        key = (at.tobytes(), u_lin, ts, self.model.pattern)
        zoh = self._zoh.get(key)
        if zoh is None:
            if len(self._zoh) >= 2:
                self._zoh.clear()
            zoh = self._zoh[key] = discretize_affine(at, u_lin, ts, self.model, self.contact)
        return key, zoh

    def _clip(self, x: np.ndarray) -> np.ndarray:
        """The model is defined on the table range: linearise at the clipped pitch."""
        tm = self.model.torque_map
        x = x.copy()
        x[0] = min(max(float(x[0]), tm.theta_min), tm.theta_max)
        return x

    def reference(self, t: float) -> np.ndarray | float:
        """Advance the reference trajectory to the step at ``t`` (s); theta_r over the horizon, rad.

        Without ``ref_rate`` the reference is ``theta_ref`` itself. Otherwise it is a
        governed ramp, planned from rest:

        * while the pitch is still moving at the start of control (falling after the
          pre-actuation, say), the present current is held;
        * from the first step at rest, theta_r starts at the pitch estimate and waits
          until the slew limit lets the current reach the one that holds it there;
        * it then moves towards ``theta_ref`` at ``ref_rate``, never more than
          ``ref_lead`` ahead of the estimate (a pitch still held on its stop by a
          current too weak to lift it does not let the reference run away);
        * an estimate more than ``replan`` off the trajectory (a fall the estimate
          showed late, a knock) voids it, and a new one is planned from the next rest.

        Over the horizon, at the instants the predicted states describe
        (``t + delay + j T_s``), the ramp is extrapolated at ``ref_rate``. Called once
        per control step.
        """
        p = self.params
        target = self.u["theta_ref"]
        if p.ref_rate <= 0.0:
            return target
        tm = self.model.torque_map
        theta = min(max(self.u["theta_hat"], tm.theta_min), tm.theta_max)
        if self.ref_now is not None and 0.0 < p.replan < abs(theta - self.ref_now):
            self.ref_now = None  # the pitch has left the plan (a fall, a knock)
        if self.ref_now is None:
            if abs(self.u["omega_hat"]) > p.rest_rate:
                self.waiting = True
                return theta
            self.waiting = False
            need = abs(self._hold_current(theta) + self.d_hat - self.measured_current())
            self.ref_wait = t + math.ceil(need / p.du_max - 1e-9) * self.ts
            self.ref_now, self.ref_t = theta, t
        r, up = self.ref_now, target >= self.ref_now
        if t >= self.ref_wait - 1e-9:
            r = r + (1.0 if up else -1.0) * p.ref_rate * (t - self.ref_t)
            if p.ref_lead > 0.0:
                ahead = self.u["theta_hat"] + (p.ref_lead if up else -p.ref_lead)
                r = max(min(r, ahead), self.ref_now) if up else min(max(r, ahead), self.ref_now)
            r = min(r, target) if up else max(r, target)
        self.ref_now, self.ref_t = r, t
        lead = (self.delay_s if p.delay_compensation else 0.0) + self.ts * self._steps
        reach = p.ref_rate * np.maximum(lead - max(self.ref_wait - t, 0.0), 0.0)
        return np.minimum(r + reach, target) if up else np.maximum(r - reach, target)

    def _planned_ahead(self, ref_now: float, target: float) -> float:
        """The reference trajectory one delay and one step past its present point
        ``ref_now`` (the instant the model is linearised at), no further than ``target``,
        rad."""
        p = self.params
        lead = (self.delay_s if p.delay_compensation else 0.0) + self.ts
        if target >= ref_now:
            return min(ref_now + p.ref_rate * lead, target)
        return max(ref_now - p.ref_rate * lead, target)

    def input_target(self, ref: np.ndarray | float) -> np.ndarray:
        """The current the input weight R pulls u_j towards over the horizon, A.

        The current that holds theta_r,j statically plus the estimated input
        disturbance d; the present current while waiting for the pitch to come to rest.
        """
        N = self.params.N_p
        if self.waiting:
            return np.full(N, self.measured_current())
        refs = ref.tolist() if isinstance(ref, np.ndarray) else [float(ref)] * N
        held: dict[float, float] = {}  # the ramp ends on the target: repeated values
        for r in refs:
            if r not in held:
                held[r] = self._hold_current(r)
        return np.array([held[r] for r in refs]) + self.d_hat

    def _observe_disturbance(self, theta: float, omega: float, current: float) -> None:
        """Update d, the current the model lacks to hold the measured pitch, A.

        Off the stops and near rest, the plant holds ``theta`` with ``current``, so
        ``d -> current - i_eq(theta)`` with time constant ``disturbance_time_s``. Resting
        on the lower stop with ``current`` flowing proves only that lifting needs more,
        ``d >= current - i_eq(theta_min)``; pressed on the upper stop, only that the
        current is more than holds it there, ``d <= current - i_eq(theta_max)``. The
        pitch is on the stop, whatever its estimate, while the current (less d) is below
        the lift-off current ``i_eq(theta_min)``, the least that holds any pitch above the
        stop: an estimate still off by more than ``contact_tol`` (the EKF's before its
        first frames) must not read as a pitch held without current. The model is then
        driven by ``u - d``.
        """
        p = self.params
        tm = self.model.torque_map
        lift_off = self._hold_current(tm.theta_min)
        if theta <= tm.theta_min + p.contact_tol or current - self.d_hat < lift_off:
            self.d_hat = max(self.d_hat, current - lift_off)
        elif theta >= tm.theta_max - p.contact_tol:
            self.d_hat = min(self.d_hat, current - self._hold_current(tm.theta_max))
        elif abs(omega) <= p.rest_rate:
            gain = min(self.ts / p.disturbance_time_s, 1.0)
            self.d_hat += gain * (current - self._hold_current(theta) - self.d_hat)
        self.d_hat = min(max(self.d_hat, -p.u_max), p.u_max)

    def _resting_target(self) -> bool:
        """Is ``theta_ref`` on the lower stop (within ``contact_tol``)?

        Every current below lift-off holds a pitch there, on the stop; the linear model,
        which does not know the stop, would hold it at the lift-off current, where the
        pitch balances between the stop and a few degrees above it.
        """
        return self.u["theta_ref"] <= self.model.torque_map.theta_min + self.params.contact_tol

    def _rest(self) -> float:
        """Lay the pitch on the lower stop: the command falls to 0 A within the slew
        limit (the stop holds the target without current), A."""
        p = self.params
        cmd = min(max(0.0, self.u_prev - p.du_max), self.u_prev + p.du_max)
        self.last_status = "rest"
        self.u_prev = cmd
        return cmd

    def _hold_current(self, theta: float) -> float:
        """The pattern current that holds ``theta`` (rad) statically, within [0, u_max], A."""
        i0 = self.model.equilibrium_current(float(theta))
        if not math.isfinite(i0):
            return self.params.u_max
        return min(max(i0, 0.0), self.params.u_max)

    def choose_pattern(self, pitch: float) -> None:
        """With ``pattern = 2``, the pattern that holds ``pitch`` (rad) within
        ``reach_fraction`` of ``u_max`` (:func:`components.dynamics.holding_pattern`):
        the diagonal pair within its reach, beyond it the pair with the least share of
        coils 2 and 4. Called with the planned pitch, so the pattern follows the
        trajectory continuously.
        """
        if not self.blended:
            return
        diagonal = self.models[DIAGONAL]
        tm = diagonal.torque_map
        pitch = min(max(float(pitch), tm.theta_min), tm.theta_max)
        chosen = holding_pattern(diagonal, pitch, self.params.reach_fraction * self.params.u_max)
        if chosen != self.pattern:
            self.pattern = chosen
            self.model = diagonal if chosen == DIAGONAL else replace(diagonal, pattern=chosen)

    def estimate_unfit(self, t: float) -> bool:
        """Hold at ``t`` (s)? True from a limit's crossing until ``recover_s`` of health."""
        p = self.params
        var, age = self.u["var_theta"], self.u["age"]
        bad = (p.fallback_var > 0.0 and var > p.fallback_var) or (
            p.fallback_age_s > 0.0 and age > p.fallback_age_s
        )
        if bad:
            self.holds += 0 if self.holding else 1
            self.holding, self.healthy_t = True, None
        elif self.holding:
            if self.healthy_t is None:
                self.healthy_t = t
            if t - self.healthy_t >= p.recover_s - 1e-9:
                self.holding, self.healthy_t = False, None
        return self.holding

    def hold(self, t: float) -> float:
        """The safe-hold command at ``t`` (s): i_eq(last reference) + d, slew-limited, A."""
        p = self.params
        ref = self.u["theta_ref"] if self.ref_now is None else self.ref_now
        if self.ref_now is not None:
            self.ref_t = t  # the reference trajectory waits for the estimate
        target = min(max(self._hold_current(ref) + self.d_hat, -p.u_max), p.u_max)
        cmd = min(max(target, self.u_prev - p.du_max), self.u_prev + p.du_max)
        self.last_status = "hold"
        self.u_prev = cmd
        return cmd

    def check_start(self, t: float) -> None:
        """A target beyond the coils' reach stops the set-up."""
        self.check_target(t, self.reach, self.limit, self.authority)

    def compute(self, t: float) -> float:
        p = self.params
        self.check_target(t, self.reach, self.limit, self.authority)
        if self.estimate_unfit(t):
            return self.hold(t)
        N, nx = p.N_p, 3
        # The pattern holds the pitch planned for the first predicted instant, where the
        # model is linearised (before the first plan, which starts at the estimate: the
        # estimate), but no higher than the target: a plan from above runs through
        # pitches no pattern holds stably (saddles above the reach), so it is flown with
        # the target's pattern. A plan within the reach (a reference step down from a
        # target past the pair's, say) follows its planned pitch down as it does up:
        # switching to the target's pattern at once would drop coils 2 and 4 in one step.
        # One pattern per step: d is observed in its current.
        target = self.u["theta_ref"]
        ref_now = self.ref_now
        planned = self.u["theta_hat"] if ref_now is None else self._planned_ahead(ref_now, target)
        within = ref_now is not None and planned <= self.reach[1]
        self.choose_pattern(planned if within else min(planned, target))
        x0 = np.array([self.u["theta_hat"], self.u["omega_hat"], self.measured_current()])
        if p.disturbance_time_s > 0.0:
            self._observe_disturbance(float(x0[0]), float(x0[1]), float(x0[2]))
        ref = self.reference(t)
        if self._resting_target() and (self.ref_now is None or self.ref_now <= target):
            return self._rest()
        if p.ref_rate > 0.0:
            # Linearise at the equilibrium that holds the reference now: the prediction
            # is of the deviation from the planned trajectory, well conditioned even while
            # the pitch still rests on a stop.
            th_r = float(np.atleast_1d(ref)[0])
            u_r = self._hold_current(th_r)
            lin, u_lin = self._clip(np.array([th_r, 0.0, u_r])), u_r
        else:
            lin, u_lin = None, self.u_prev
        if p.delay_compensation and self.delay_s > 0:
            x0 = self._clip(x0)
            at = x0 if lin is None else lin
            Ad, Bd, dd = self._discretize(at, u_lin, self.delay_s)[1]
            x0 = Ad @ x0 + Bd[:, 0] * (self.u_prev - self.d_hat) + dd
        x0 = self._clip(x0)
        at = x0 if lin is None else lin
        key, (A, B, d) = self._discretize(at, u_lin, self.ts)
        d = d - B[:, 0] * self.d_hat  # the plant is driven by u - d
        lo, hi = self.qp.lower, self.qp.upper
        # Dynamics rows: x_1 = A x0 + d, then x_j+1 - A x_j - B u_j = d. The amplitude
        # and slew bounds are constant (set up once) but for the first move's.
        eq = lo[: N * nx].reshape(N, nx)
        eq[0] = A @ x0 + d
        eq[1:] = d
        hi[: N * nx] = lo[: N * nx]
        base = N * nx + N
        lo[base] = self.u_prev - p.du_max
        hi[base] = self.u_prev + p.du_max
        q = self.qp.q
        q[:] = 0.0
        q[0 : N * nx : nx] = -2.0 * p.Q_theta * ref
        if p.input_target:
            # R (u_j - i_eq(theta_r,j) - d)^2: the input weight pulls towards the current
            # that holds the reference trajectory, corrected by the integrated pitch
            # error d (offset-free against a torque map or gravity moment off by a factor).
            q[N * nx : N * nx + N] += -2.0 * p.R * self.input_target(ref)
        q[N * nx] += -2.0 * p.S * self.u_prev
        # One banded factorisation per model (a held reference keeps it). A singular
        # KKT matrix (no input weight, R = S = 0) leaves the model to OSQP.
        if p.exact_solve and key not in (self._kkt_key, self._kkt_singular):
            try:
                self.kkt.factor(self._constraint_matrix(key, A, B))
                self._kkt_key = key
            except RuntimeError:
                self._kkt_key, self._kkt_singular = None, key
        if p.exact_solve and key == self._kkt_key:
            z = self.kkt.solve(q, lo[: N * nx])
            if self.qp.within_bounds(z[N * nx :], lo, hi):
                return self._exact(float(z[N * nx]))
        if p.exact_solve == 2:
            # A bound is active: the QP over the inputs, condensed once per model, by a
            # dual active-set method warm-started from the last active set.
            if key != self.input_qp.key:
                self.input_qp.set_model(key, A, B)
            u, _ = self.input_qp.solve(x0, d, q, lo[N * nx :], hi[N * nx :])
            if u is not None:
                self.active_set_solves += 1
                return self._exact(self._admissible(float(u[0])))
        return self._solve_osqp(key, A, B, q, lo, hi)

    def _constraint_matrix(self, key: object, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """The constraint-matrix values (CSC order) of the model (A_k, B_k) called ``key``,
        made once per model."""
        if key != self._ax[0]:
            self._ax = (key, self.qp.constraint_values(A, B))
        return self._ax[1]

    def _admissible(self, u0: float) -> float:
        """The first input ``u0`` (A) within the amplitude and then the slew bound (a
        solver stops within its tolerance of them)."""
        p = self.params
        cmd = min(max(u0, -p.u_max), p.u_max)
        return min(max(cmd, self.u_prev - p.du_max), self.u_prev + p.du_max)

    def _exact(self, cmd: float) -> float:
        """Record an exactly solved step and command its first input ``cmd``, A."""
        self.solves += 1
        self.exact_solves += 1
        self.last_status = "solved"
        self.u_prev = cmd
        return cmd

    def _solve_osqp(
        self,
        key: object,
        A: np.ndarray,
        B: np.ndarray,
        q: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> float:
        """The first input of OSQP's solution, A, or the previous command if it fails."""
        p = self.params
        N, nx = p.N_p, 3
        if key == self._osqp_key:  # the same model: OSQP keeps its factorisation
            self.solver.update(q=q, l=lo, u=hi)
        else:
            self.solver.update(q=q, l=lo, u=hi, Ax=self._constraint_matrix(key, A, B))
            self._osqp_key = key
        res = self.solver.solve(raise_error=False)
        self.solves += 1
        status = str(res.info.status)
        self.last_status = status
        if (
            status in ("solved", "solved inaccurate")
            and res.x is not None
            and np.all(np.isfinite(res.x))
        ):
            cmd = self._admissible(float(res.x[N * nx]))
        else:
            self.failures += 1
            cmd = min(max(self.u_prev, -p.u_max), p.u_max)
        self.u_prev = cmd
        return cmd
