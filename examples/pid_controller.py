"""A PID pitch controller for the controller slot, written as a user's Block.

Build it into an FMU and put it into a paper scenario::

    capsule-cosim build --component pid_controller.py:PidController
    capsule-cosim swap mpc_cam30_0to30 --slot controller --fmu PidController.fmu \\
        --step 0.02 --out pid_cam30_0to30.ssp
    capsule-cosim run pid_cam30_0to30.ssp

The control law, at ``rate_hz`` from ``control_start_s`` (zero command before), a PID
with two degrees of freedom::

    e_k = r_k - theta_hat_k
    u_k = i_ff(r_k) + s(r_k) (Kp e_k - Kd omega_hat_k) + I_k,   I_k = I_{k-1} + s(r_k) Ki T e_k

on the diagonal coil pair (u1 = u3 = u_k), limited to ``|u| <= u_max`` and to the slew
``|u_k - u_{k-1}| <= slew_a_per_s T``, the MPC's actuator limits. ``i_ff`` is the
static-balance current from the project's torque table (the model knowledge the MPC
has too), so the integral only corrects model errors; it is frozen while a limit acts
(conditional integration), so it never winds up. The gains are those at
``gain_theta``, scheduled by ``s(r) = i_eq'(r) / i_eq'(gain_theta)``
(:func:`balance_slope`): the plant's static gain ``1 / i_eq'`` is 13 times larger near
lift-off than at 30 deg. ``r`` is theta_ref through a critically damped second-order
prefilter of bandwidth ``ref_bandwidth_rad_s``, started at the estimate once the
command has reached the balance current there, so the capsule lifts off and follows
the reference slowly against its pitch mode. Gains and bandwidth are the design of
``pid_design.py`` on the plant linearised by ``components.dynamics``.

The measured coil currents ``i1..i4`` are inputs because the controller slot's
contract has them (the scenario connects them); this controller does not use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from capsule_cosim.components.base import Block, Parameters, Port, SampleClock, parameter
from capsule_cosim.components.dynamics import PitchModel
from capsule_cosim.components.parameters import (
    DIAGONAL,
    THETA_REF,
    MpcParams,
    PlantParams,
    ScheduleParams,
)


def balance_slope(model: PitchModel, theta: float) -> float:
    """d i_eq / d theta (A/rad) of the static-balance current ``m g L cos(theta) / tau_p``."""
    tau, dtau = model.pattern_tau(theta), model.pattern_dtau(theta)
    return model.mgL * (-math.sin(theta) * tau - math.cos(theta) * dtau) / tau**2


@dataclass(frozen=True)
class PidParams(Parameters):
    """Gains, rate, schedule and limits of :class:`PidController`."""

    kp: float = parameter(
        0.195, "A/rad", "proportional gain Kp", "design: MIGO, Ms <= 1.4 (pid_design.py)"
    )
    ki: float = parameter(
        2.6, "A/(rad.s)", "integral gain Ki", "design: MIGO, Ms <= 1.4 (pid_design.py)", low=0.0
    )
    kd: float = parameter(
        0.0, "A.s/rad", "derivative gain Kd, on omega_hat", "design: 0 (pid_design.py)"
    )
    gain_theta: float = parameter(
        math.radians(30.0),
        "rad",
        "operating point of Kp, Ki, Kd (scheduled by the balance-current slope elsewhere)",
        "design point (pid_design.py)",
        low=0.0,
        high=math.radians(40.0),
    )
    ref_bandwidth_rad_s: float = parameter(
        1.49,
        "rad/s",
        "natural frequency w_r of the critically damped reference prefilter",
        "design: pitch-mode excitation <= 0.5 deg on 0 -> 30 deg (pid_design.py)",
        low=0.0,
        low_open=True,
    )
    rate_hz: float = parameter(
        50.0, "Hz", "sample rate 1/T", "the estimator's rate", low=0.0, low_open=True
    )
    control_start_s: float = parameter(
        ScheduleParams.control_start_s,
        "s",
        "control starts",
        "= ScheduleParams.control_start_s (paper IV-C: t = 1 s)",
        low=0.0,
    )
    u_max: float = parameter(
        MpcParams.u_max,
        "A",
        "amplitude limit |u|",
        "= MpcParams.u_max (paper III-B)",
        low=0.0,
        low_open=True,
    )
    slew_a_per_s: float = parameter(
        MpcParams.du_max / MpcParams.design_period_s,
        "A/s",
        "slew limit of the command",
        "= MpcParams.du_max / MpcParams.design_period_s (NI 9505 slew)",
        low=0.0,
        low_open=True,
    )
    feedforward: int = parameter(
        1, "1", "1: add the static-balance current at theta_ref", "design option", low=0, high=1
    )
    alpha: float = parameter(
        PlantParams.alpha,
        "1",
        "torque-map scale in the feedforward's model",
        "= PlantParams.alpha",
        low=0.0,
        low_open=True,
    )


class PidController(Block):
    """PID pitch controller with static-balance feedforward and the MPC's actuator limits."""

    INPUTS = (
        Port("theta_ref", "rad", "pitch reference", THETA_REF, display_unit="deg"),
        Port("theta_hat", "rad", "pitch estimate", display_unit="deg"),
        Port("omega_hat", "rad/s", "pitch-rate estimate"),
        *(Port(f"i{k}", "A", f"measured current of coil {k} (unused)") for k in range(1, 5)),
    )
    OUTPUTS = tuple(Port(f"u{k}", "A", f"current command of coil {k}") for k in range(1, 5))
    SAMPLE_RATE_ATTR = "rate_hz"

    def __init__(self, params: PidParams | None = None) -> None:
        super().__init__()
        self.params = params or PidParams()
        p = self.params
        self.model = PitchModel.from_params(PlantParams(alpha=p.alpha))
        w = p.ref_bandwidth_rad_s
        # r'' = w^2 (theta_ref - r) - 2 w r', exact over one period with theta_ref held.
        m = expm(
            np.array([[0.0, 1.0, 0.0], [-w * w, -2.0 * w, w * w], [0.0, 0.0, 0.0]]) / p.rate_hz
        )
        self.prefilter = (m[:2, :2].copy(), m[:2, 2].copy())
        self.slope0 = balance_slope(self.model, p.gain_theta)
        self.reset()

    def reset(self) -> None:
        """Before control start: zero command, empty integral."""
        p = self.params
        self.clock = SampleClock(p.rate_hz, phase_s=p.control_start_s)
        self.integral = 0.0
        self.command = 0.0
        self.reference: np.ndarray | None = None
        self.loading = True
        self._publish(0.0)

    def _publish(self, u: float) -> None:
        for k in range(4):
            self.y[f"u{k + 1}"] = DIAGONAL[k] * u

    def feedforward(self, theta_ref: float) -> float:
        """Static-balance current at ``theta_ref`` (A), within [0, u_max]; 0 if disabled."""
        p = self.params
        if not p.feedforward:
            return 0.0
        i0 = self.model.equilibrium_current(theta_ref)
        return min(max(i0, 0.0), p.u_max) if math.isfinite(i0) else p.u_max

    def schedule(self, r: float) -> float:
        """Gain scale ``s(r) = i_eq'(r) / i_eq'(gain_theta)``, 1 (0 where i_eq' <= 0)."""
        return max(balance_slope(self.model, r), 0.0) / self.slope0

    def _compute(self) -> float:
        p, u = self.params, self.u
        T = 1.0 / p.rate_hz
        if self.reference is None:
            # the plan starts at the estimate, within the pitch range: on the lower stop a
            # noisy estimate reads a little below 0, outside the torque map
            start = min(max(u["theta_hat"], 0.0), math.pi / 2)
            self.reference = np.array([start, 0.0])
        elif not self.loading:
            a, b = self.prefilter
            self.reference = a @ self.reference + b * u["theta_ref"]
        r = float(self.reference[0])
        e = r - u["theta_hat"]
        s = self.schedule(r)
        fixed = self.feedforward(r) + s * (p.kp * e - p.kd * u["omega_hat"])
        integral = self.integral + s * p.ki * T * e
        target = fixed + integral
        step = p.slew_a_per_s * T
        limited = min(max(target, -p.u_max, self.command - step), p.u_max, self.command + step)
        if limited == target:
            self.integral = integral
        self.loading = self.loading and limited != target
        return limited

    def _step(self, t: float, h: float) -> None:
        for _ in self.clock.due(t, h):
            self.command = self._compute()
        self._publish(self.command)
