"""The exact lifted periodic model of the sampled closed loop (paper III-IV).

:func:`lifted_loop` runs :class:`LinearLoopSim` over one least common period T_L of all
the loop's clocks, after a warm-up that fills its queues, at the loop's steady state
near theta_ref (the governed reference constant there), with the EKF's *periodic* (not
merely steady-state) Kalman gains. The result is the monodromy matrix over T_L as a
discrete-time :class:`control.StateSpace`; the loop is stable iff its spectral radius is
below one. :func:`linear_response` runs the same linear loop from t = 0 as a time
response, to compare with the nonlinear blocks.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import control
import numpy as np

from capsule_cosim.components.parameters import EkfParams, G
from capsule_cosim.harness.analysis.loop_case import LoopCase
from capsule_cosim.harness.analysis.loop_sim import LinearLoopSim, MeasurementRecord
from capsule_cosim.harness.analysis.mpc_gain import MpcFeedback, mpc_feedback
from capsule_cosim.harness.master import gcd, rate_to_period, to_fraction

MAX_PERIOD_S = 100.0
"""Longest least common period the analysis builds a lifted loop over, s (one loop then
takes seconds of CPU; its cost grows with the period)."""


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
    def decay_rate(self) -> float:
        """Decay rate of the slowest mode, ``-ln(rho) / T_L``, 1/s (<= 0: not decaying)."""
        return -self.growth_rate

    @property
    def stable(self) -> bool:
        """rho < 1."""
        return self.spectral_radius < 1.0


def _lcm(values: Sequence[Fraction]) -> Fraction:
    """Least common multiple of positive rationals (``a b / gcd(a, b)``, folded)."""
    out = values[0]
    for v in values[1:]:
        out = out * v / gcd((out, v))
    return out


def lifted_period(rates: Iterable[float], step: float) -> float:
    """Least common period T_L of clocks at ``rates`` (Hz), a multiple of ``step``, s.

    Parameters
    ----------
    rates : iterable of float
        Sample rates of the loop's clocks, Hz (simple rationals).
    step : float
        Communication step h, s.

    Raises
    ------
    capsule_cosim.harness.master.TimeError
        If a rate or the step is not a simple rational.
    """
    return float(_lcm([rate_to_period(r) for r in rates] + [to_fraction(step)]))


def loop_period(case: LoopCase) -> float:
    """Least common period T_L of the clocks of ``case`` (MPC, camera frames and hold,
    IMU, estimator) and its communication step, s (:func:`lifted_period`)."""
    rates = [
        case.mpc.rate_hz,
        case.camera.frame_rate_hz,
        case.camera.hold_rate_hz,
        case.imu.rate_hz,
        case.estimator.rate_hz,
    ]
    return lifted_period(rates, case.step)


def _ekf_periodic_gains(
    ops: list[tuple[str, float]],
    est: EkfParams,
    theta0: float,
    tol: float = 1e-13,
    iterations: int = 5000,
) -> list[np.ndarray]:
    """Kalman gains of the EKF's periodic steady state over one period of ``ops``.

    The covariance recursion of :class:`components.estimators.Ekf` (filterpy: predict
    ``P = F P F' + Q``; Joseph-form updates) with the Jacobians at theta0 (at rest) is
    iterated over the period until P repeats; returns the gain of every update in order
    (a zero matrix for a predict). At rest the filter's gyro-integration term of Q is
    nil (it counts only rate changes beyond what the gyro noise explains).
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


def lifted_loop(case: LoopCase, input_gain: float = 1.0, input_delay: float = 0.0) -> LiftedLoop:
    """Exact linear periodic model of the sampled loop at its steady state near theta_ref.

    Parameters
    ----------
    case : LoopCase
        The loop.
    input_gain : float
        Extra gain k on the plant input (the command into the drivers), 1; used to
        find the gain range (:func:`lifted_gain_margin`).
    input_delay : float
        Extra pure delay on the command into the drivers, s, unknown to the MPC; used
        to find the delay margin at the plant input (:func:`delay_margin`).

    Returns
    -------
    LiftedLoop
        The monodromy over the least common period T_L as a discrete
        :class:`control.StateSpace` and its spectral radius.
    """
    plant = case.pitch_model()
    fb = mpc_feedback(case.mpc, case.theta_ref, plant)
    period = loop_period(case)
    h = case.step
    warm = (
        case.mpc.control_start_s
        + fb.delay
        + input_delay
        + case.camera.latency_s
        + case.imu.latency_s
        + 3.0 / case.camera.hold_rate_hz
        + 3.0 / case.estimator.rate_hz
    )
    n_a = math.ceil(warm / period) * round(period / h)
    n_b = n_a + round(period / h)

    def sim(gains: list[np.ndarray] | None) -> LinearLoopSim:
        return LinearLoopSim(case, fb, plant, gains, input_gain, input_delay)

    # Pass 1: structure only; record the EKF's operations and what the MPC reads.
    first = sim(None)
    for k in range(n_b):
        if k == n_a:
            first.recording = True
        first.step(k * h)
    gains = None
    if isinstance(case.estimator, EkfParams):
        gains = _ekf_periodic_gains(first.ekf_ops, case.estimator, fb.theta_op)

    # Pass 2: numeric over one period from t_a.
    second = sim(gains)
    for k in range(n_a):
        second.step(k * h)
    names = second.start_numeric()
    for k in range(n_a, n_b):
        second.step(k * h)
    if len(second.slots()) != len(names):
        raise RuntimeError("lifted model: the loop's queues are not periodic over T_L")
    Phi = second.read_state()
    n = Phi.shape[0]
    sys = control.ss(Phi, np.zeros((n, 1)), np.zeros((1, n)), np.zeros((1, 1)), dt=period)
    rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
    return LiftedLoop(
        case=case,
        period=period,
        monodromy=sys,
        state_names=names,
        spectral_radius=rho,
        feedback=fb,
        records=first.records,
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
    plant = case.pitch_model()
    fb = mpc_feedback(case.mpc, case.theta_ref, plant)
    h = case.step
    n_steps = round(stop_time / h)
    sim = LinearLoopSim(case, fb, plant, None)
    for k in range(n_steps):
        sim.recording = True
        sim.step(k * h)
    gains = None
    if isinstance(case.estimator, EkfParams):
        gains = _ekf_transient_gains(sim.ekf_ops, case.estimator, fb.theta_op)
    sim = LinearLoopSim(case, fb, plant, gains)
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
