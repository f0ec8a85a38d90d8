"""Parameters of the controllers: the schedule, the controller's copy of the model, the
MPC and the on-off baseline (units and sources: :mod:`components.parameters`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..base import Parameters, parameter
from ..faults import FallbackParams
from ..governor import ReferenceParams
from .plant import DriverParams, PlantParams

THETA_REF = math.radians(30.0)
"""Target pitch theta_ref of the paper's trials, rad: 30 deg (paper IV-B, both manoeuvres)."""
SETTLING_BAND_DEG = 2.5
"""Settling band: enter and stay within +-2.5 deg of the target, deg (paper IV-B)."""


@dataclass(frozen=True)
class ScheduleParams(Parameters):
    """When control starts, and the open-loop pre-actuation before it (paper IV-B)."""

    control_start_s: float = parameter(1.0, "s", "control starts", "paper IV-C: t = 1 s", low=0.0)
    preact_current: float = parameter(
        0.0,
        "A",
        "pre-actuation current on the diagonal pair",
        "paper IV-B: 0.3 A (90->30)",
        low=-DriverParams.i_max,
        high=DriverParams.i_max,
    )
    rate_hz: float = parameter(
        100.0, "Hz", "switching-logic rate", "assumed (LabVIEW loop)", low=0.0, low_open=True
    )
    preact_duration_s: float = parameter(
        0.0,
        "s",
        "pre-actuation duration, ending at control start",
        "paper IV-B: 0.15 s (90->30)",
        low=0.0,
    )


@dataclass(frozen=True)
class ModelKnowledge(Parameters):
    """What a model-based controller assumes about the plant (its own copy, by name)."""

    alpha: float = parameter(
        PlantParams.alpha,
        "1",
        "torque-map scale in the controller's model",
        "= PlantParams.alpha",
        low=0.0,
        low_open=True,
    )
    c_theta: float = parameter(
        PlantParams.c_theta,
        "N.m.s/rad",
        "contact damping in the controller's model",
        "= PlantParams.c_theta",
        low=0.0,
    )
    table_path: str = parameter(
        "", "", "actuation table CSV; empty: the committed FE table", "components/data", fmi=False
    )


@dataclass(frozen=True)
class MpcParams(ScheduleParams, ModelKnowledge, FallbackParams, ReferenceParams):
    """Constrained linear-time-varying MPC (paper III-B), with a safe hold on a bad estimate."""

    rate_hz: float = parameter(
        10.0,
        "Hz",
        "control update rate 1/T_s",
        "paper III-C: 6-10 Hz (QP 100-150 ms); 10 Hz, the upper end",
        low=0.0,
        low_open=True,
    )
    delay_s: float = parameter(
        -1.0,
        "s",
        "computation delay from sampling to command; negative: one period",
        "paper III-C: the QP takes one period",
    )
    design_period_s: float = parameter(
        0.1,
        "s",
        "period T_d at which N_p, Q_theta, Q_omega, R, S and du_max are stated; at the "
        "period T_s = 1/rate_hz they are rescaled (see per_step); 0: per step at any rate",
        "design: the paper's 10 Hz (docs/calibration.md)",
        low=0.0,
    )
    N_p: int = parameter(20, "1", "horizon, steps of T_d", "design: 2 s", low=1, high=200)
    Q_theta: float = parameter(
        10.0,
        "1/rad2",
        "pitch error weight per step of T_d",
        "design (docs/calibration.md)",
        low=0.0,
    )
    Q_omega: float = parameter(
        0.0,
        "s2/rad2",
        "pitch rate weight per step of T_d",
        "design: none; at 6-10 Hz on 100-150 ms old estimates the phase of the 2-6 Hz "
        "pitch mode is unknown, so a rate weight damps it with an uncertain sign "
        "(docs/calibration.md, 'Design of the loop')",
        low=0.0,
    )
    R: float = parameter(
        10.0,
        "1/A2",
        "input weight per step of T_d on u - i_eq(theta_r) (input_target = 1) or on u",
        "design (docs/calibration.md)",
        low=0.0,
    )
    S: float = parameter(
        1200.0,
        "1/A2",
        "input-variation weight per step of T_d",
        "design (docs/calibration.md)",
        low=0.0,
    )
    du_max: float = parameter(
        0.05,
        "A",
        "slew limit per step of T_d |u_k - u_k-1| (du_max / T_d = 0.5 A/s)",
        "design: 0.5 A/s, the slew limit of paper III-B (docs/calibration.md)",
        low=0.0,
        low_open=True,
    )
    u_max: float = parameter(1.0, "A", "amplitude limit |u|", "paper III-B", low=0.0, low_open=True)
    tau_c: float = parameter(
        DriverParams.tau_c,
        "s",
        "driver time constant in the prediction model",
        "= DriverParams.tau_c",
        low=0.0,
        low_open=True,
    )
    delay_compensation: int = parameter(
        1,
        "1",
        "1: predict the state over the computation delay before solving",
        "design option",
        low=0,
        high=1,
    )
    pattern: int = parameter(
        2,
        "1",
        "0: diagonal pair; 1: vertical (all four); 2: the diagonal pair, with the least "
        "share of coils 2 and 4 that holds the planned pitch beyond its reach",
        "paper II-D: the two excitation modes",
        low=0,
        high=2,
    )
    reach_fraction: float = parameter(
        0.9,
        "1",
        "largest holding current of the pattern, as a fraction of u_max, for pattern 2",
        "design: leaves 10 % of the current range for regulation",
        low=0.0,
        low_open=True,
        high=1.0,
    )
    input_target: int = parameter(
        1,
        "1",
        "1: R weighs u - i_eq(theta_r), the current holding the reference; 0: R weighs u",
        "design option",
        low=0,
        high=1,
    )
    disturbance_time_s: float = parameter(
        1.0,
        "s",
        "time constant of the input-disturbance estimate d (0: none; offset-free tracking)",
        "design: slower than the 1 Hz feedback low-pass, faster than a 20 s trial",
        low=0.0,
    )
    rest_rate: float = parameter(
        0.1,
        "rad/s",
        "largest |omega_hat| at which the pitch counts as at rest for the estimate of d",
        "design: 5.7 deg/s, about 0.6 of the 10 deg/s reference rate (ref_rate), above the "
        "estimate's noise",
        low=0.0,
    )
    jitter_s: float = parameter(
        0.0,
        "s",
        "width of the uniform spread of the control period, [1/rate_hz, 1/rate_hz + jitter_s]",
        "paper III-C and IV-A: 100-150 ms per iteration (jitter_s = 0.05 at 10 Hz)",
        low=0.0,
    )
    jitter_seed: int = parameter(3, "1", "seed of the control-period jitter", "scenario", low=0)
    command_ramp: int = parameter(
        0,
        "1",
        "0: each command held until the next (a staircase); 1: ramped linearly from the "
        "last command to the new one over the period until the next",
        "design option: the paper's loop writes one setpoint per QP (0); the ramp leaves "
        "no staircase to kick a pitch mode near the MPC rate (docs/calibration.md)",
        low=0,
        high=1,
    )
    contact_tol: float = parameter(
        math.radians(1.0),
        "rad",
        "an estimate this close to a hard stop, not moving away, counts as resting on it",
        "assumed: a few camera noise standard deviations",
        low=0.0,
    )
    max_iter: int = parameter(4000, "1", "OSQP iteration limit", "solver setting", low=1)
    exact_solve: int = parameter(
        2,
        "1",
        "0: OSQP solves each step; 1: the equality-constrained QP exactly (banded KKT), OSQP "
        "where that violates a bound; 2: such a step exactly by DAQP (OSQP if DAQP fails)",
        "solver setting: the same optimum, exact to rounding where OSQP stops at 1e-5",
        low=0,
        high=2,
    )

    def per_step(self) -> MpcParams:
        """The same design stated per step of T_s = 1/rate_hz (``design_period_s`` 0).

        With k = T_s / T_d the horizon keeps its length in seconds (``N_p / k`` steps,
        rounded), the cost keeps its weight per second (``Q_theta``, ``Q_omega`` and
        ``R`` times k: each step stands for k times the time; ``S`` divided by k: a
        change ``du`` over T_s is the rate ``du / T_s``) and the slew limit its rate in
        A/s (``du_max`` times k), so the loop is one design at any rate, as the paper's
        controller ran at 6-10 Hz. At T_s = T_d the values are returned as they are.
        """
        td = self.design_period_s
        if td <= 0.0:
            return self
        ts = 1.0 / self.rate_hz
        if ts == td:
            return replace(self, design_period_s=0.0)
        k = ts / td
        return replace(
            self,
            design_period_s=0.0,
            N_p=max(1, round(self.N_p / k)),
            Q_theta=self.Q_theta * k,
            Q_omega=self.Q_omega * k,
            R=self.R * k,
            S=self.S / k,
            du_max=self.du_max * k,
        )


@dataclass(frozen=True)
class OnOffParams(ScheduleParams, ModelKnowledge):
    """On-off baseline (paper IV-B, case A)."""

    current: float = parameter(
        -1.0,
        "A",
        "fixed current on the diagonal pair; negative: from the table, static equilibrium at theta_ref",
        "paper IV-B: fixed current until quasi-steady",
        low=-DriverParams.i_max,
        high=DriverParams.i_max,
    )
