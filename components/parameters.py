"""Every parameter of the capsule components, with its unit and source.

Sources are marked *paper* (with the section), *derived* (how), *datasheet* (part
named by the paper), *literature*, *design* (the rule, in ``docs/calibration.md``) or
*assumed*. The paper does not give damping, alpha, tau_c, du_max, noise levels or the
gyro bias; ``docs/calibration.md`` says where each of those values comes from.

All values are SI: m, kg, s, rad, A, V, ohm, H.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from .base import Parameters, parameter
from .faults import CameraOnlyFaultParams, EkfFaultParams, FallbackParams, SensorFaultParams
from .filters import FeedbackFilterParams
from .geometry import CapsuleGeometry, CoilGeometry
from .governor import ReferenceParams

G = 9.81
"""Gravitational acceleration, m/s^2."""

DIAGONAL = (1.0, 0.0, 1.0, 0.0)
"""Diagonal excitation pattern (coils 1 and 3), paper section II-D mode (i)."""
VERTICAL = (1.0, 1.0, 1.0, 1.0)
"""Vertical excitation pattern (all four coils), paper section II-D mode (ii)."""
PATTERNS = {"diagonal": DIAGONAL, "vertical": VERTICAL}


@dataclass(frozen=True)
class PlantParams(Parameters):
    """Pitch dynamics of the capsule (paper, section III-A).

    ``I_p theta'' = alpha sum_k i_k tau_k(theta) - m g L cos(theta) - c_theta theta'``,
    hard stops at theta_min and theta_max.
    """

    alpha: float = parameter(
        1.0,
        "1",
        "scale alpha of the FE torque map (remanence, tolerances, idealisations)",
        "FE table as computed: 1.0, no measured correction (paper III-A introduces alpha)",
        low=0.0,
        low_open=True,
    )
    c_theta: float = parameter(
        2.0e-7,
        "N.m.s/rad",
        "viscous contact damping of the rolling contact on the silicone surface",
        "literature range: damping ratio c_theta / (2 I_p w_n) = 0.0015 at 30 deg, inside "
        "0.0005-0.012 for rim rolling on Shore A 18 silicone (loss factor 0.05-0.15, "
        "Greenwood-Tabor hysteresis); the paper's 'low inherent damping' (VI-A) "
        "(docs/calibration.md, 'Physical model review')",
        low=0.0,
    )
    restitution: float = parameter(
        0.2,
        "1",
        "coefficient of restitution at the hard stops (0 deg surface, 90 deg upright)",
        "assumed: soft silicone (Shore A 18) absorbs most of an impact",
        low=0.0,
        high=1.0,
    )
    theta_min: float = parameter(
        0.0, "rad", "lower hard stop: lying on the surface", "paper III-A: theta in [0, pi/2]"
    )
    theta_max: float = parameter(
        math.pi / 2, "rad", "upper hard stop: upright", "paper III-A: theta in [0, pi/2]"
    )
    theta0: float = parameter(
        0.0, "rad", "initial pitch", "scenario (0 or 90 deg, paper IV-B)", low=0.0, high=math.pi / 2
    )
    omega0: float = parameter(0.0, "rad/s", "initial pitch rate", "scenario: at rest")
    substep_s: float = parameter(
        5.0e-4,
        "s",
        "fixed RK4 sub-step inside a communication step",
        "derived: 6e-7 deg max error over a 10 s oscillation against solve_ivp, "
        "0.01 deg required (tests/test_plant.py); 0.25 ms cost 1.6x the time for 1e-7 deg",
        low=0.0,
        low_open=True,
        high=0.01,
    )
    table_path: str = parameter(
        "",
        "",
        "actuation table CSV; empty: the committed FE table",
        "components/data/actuation_table.csv",
        fmi=False,
    )
    capsule: CapsuleGeometry = field(default_factory=CapsuleGeometry, metadata={"fmi": False})
    coils: CoilGeometry = field(default_factory=CoilGeometry, metadata={"fmi": False})

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.theta_min < self.theta_max:
            raise ValueError("PlantParams: theta_min must be below theta_max")

    @property
    def m(self) -> float:
        """m, kg (paper II-A: 7.42 g)."""
        return self.capsule.mass

    @property
    def L(self) -> float:
        """L, contact to centre of mass, m (derived, see geometry)."""
        return self.capsule.com_distance

    @property
    def I_p(self) -> float:
        """I_p, moment of inertia about the contact point, kg m^2 (derived, see geometry)."""
        return self.capsule.inertia_contact


@dataclass(frozen=True)
class DriverParams(Parameters):
    """Current drivers (NI 9505, paper II-E and III-B), four channels."""

    tau_c: float = parameter(
        0.03,
        "s",
        "first-order time constant of the current loop, di/dt = (u_cmd - i)/tau_c",
        "within the coil's L/R of tens of ms (iron-cored coils of the paper's size); paper III-B form",
        low=0.0,
        low_open=True,
    )
    i_max: float = parameter(
        1.0, "A", "current limit per coil", "paper II-B: |i| <= 1 A", low=0.0, low_open=True
    )
    model: int = parameter(
        0,
        "1",
        "0: first-order lag (paper); 1: coil R-L with PI current loop and supply saturation",
        "paper III-B (0); derived from the winding data (1)",
        low=0,
        high=1,
    )
    supply_v: float = parameter(
        9.0, "V", "driver supply voltage", "paper IV-A: 9 V per driver", low=0.0, low_open=True
    )
    coil_r: float = parameter(
        6.1,
        "ohm",
        "coil resistance",
        "derived: 1500 turns x pi (20+38)/2 mm of 0.7 mm copper (CoilGeometry.resistance)",
        low=0.0,
        low_open=True,
    )
    coil_l: float = parameter(
        0.18,
        "H",
        "coil inductance with its iron core",
        "derived: mu0 mu_eff N^2 A / l with mu_eff = 10 for an open core of aspect 5 (assumed)",
        low=0.0,
        low_open=True,
    )
    substep_s: float = parameter(
        2.5e-4, "s", "R-L model sub-step", "derived: tau_c / 120 (PI loop)", low=0.0, low_open=True
    )


@dataclass(frozen=True)
class ImuParams(SensorFaultParams):
    """ICM-20948 IMU at the capsule centre (paper II-C and III-C), with its faults."""

    rate_hz: float = parameter(50.0, "Hz", "IMU sample rate", "paper III-C", low=0.0, low_open=True)
    gyro_noise: float = parameter(
        1.3e-3,
        "rad/s",
        "gyro white noise n_g, standard deviation per sample",
        "datasheet: 0.015 dps/sqrt(Hz) over a 25 Hz bandwidth",
        low=0.0,
    )
    gyro_bias0: float = parameter(
        0.087,
        "rad/s",
        "initial gyro bias b_g",
        "datasheet: the ICM-20948 zero-rate offset limit, +-5 dps = 0.087 rad/s "
        "(an uncalibrated part; docs/calibration.md)",
    )
    gyro_bias_walk: float = parameter(
        2.0e-4,
        "rad/s/sqrt(s)",
        "gyro bias random-walk density (b_g slowly varying, paper III-C)",
        "assumed: ICM-20948 class MEMS gyro",
        low=0.0,
    )
    acc_noise: float = parameter(
        0.011,
        "m/s2",
        "accelerometer white noise n_a, standard deviation per sample",
        "datasheet: 230 ug/sqrt(Hz) over a 25 Hz bandwidth",
        low=0.0,
    )
    acc_offset_x: float = parameter(
        0.0,
        "m/s2",
        "accelerometer zero-g offset along the body axis",
        "datasheet: ICM-20948 initial tolerance +-25 mg component-level, +-50 mg "
        "board-level (DS-000189 Table 2); 0: a part calibrated at rest",
    )
    acc_offset_z: float = parameter(
        0.0, "m/s2", "accelerometer zero-g offset normal to the body axis", "= acc_offset_x"
    )
    latency_s: float = parameter(
        0.02,
        "s",
        "delay from a sample to the IMU output (BLE notification, Bleak decoding)",
        "assumed: one 20 ms BLE connection interval, one sample per interval at 50 Hz "
        "(paper II-C streams the IMU over BLE; docs/calibration.md)",
        low=0.0,
    )
    seed: int = parameter(1, "1", "random seed", "scenario", low=0)


@dataclass(frozen=True)
class CameraParams(SensorFaultParams):
    """The front camera tracking the fiducial bands (paper II-A, III-C, IV-B), with its faults."""

    frame_rate_hz: float = parameter(
        30.0, "Hz", "acquisition rate", "paper III-C: 30 fps", low=0.0, low_open=True
    )
    hold_rate_hz: float = parameter(
        30.0,
        "Hz",
        "rate of the sample-and-hold downsampling (30, 5 or 1 Hz in the paper)",
        "paper IV-B",
        low=0.0,
        low_open=True,
    )
    latency_s: float = parameter(
        0.0,
        "s",
        "delay from capture to the held output (image processing, TCP/IP)",
        "assumed: 0, a frame processed within its capture period; 33-100 ms by the latency sweep",
        low=0.0,
    )
    noise: float = parameter(
        math.radians(0.3),
        "rad",
        "camera pitch noise v_cam, standard deviation",
        "assumed: sub-degree fiducial tracking",
        low=0.0,
    )
    seed: int = parameter(2, "1", "random seed", "scenario", low=0)


@dataclass(frozen=True)
class EkfParams(EkfFaultParams, FeedbackFilterParams):
    """EKF on [theta, b_g] (paper III-C), tolerant of stale sensors and camera outliers."""

    rate_hz: float = parameter(
        50.0, "Hz", "propagation rate (IMU rate)", "paper III-C", low=0.0, low_open=True
    )
    sigma_gyro: float = parameter(
        1.3e-3,
        "rad/s",
        "gyro noise assumed by the filter",
        "= ImuParams.gyro_noise",
        low=0.0,
        low_open=True,
    )
    sigma_bias_walk: float = parameter(
        2.0e-4,
        "rad/s/sqrt(s)",
        "bias random walk assumed by the filter",
        "= ImuParams",
        low=0.0,
        low_open=True,
    )
    sigma_acc: float = parameter(
        0.5,
        "m/s2",
        "accelerometer error assumed by the filter after the rigid-body compensation of a_lin",
        "design: the differenced omega' lags half a sample (a third of L theta'' at 5 Hz, "
        "0.07 m/s2 per degree of residual oscillation) plus the lever arm's model error; "
        "noise 0.011 m/s2 (ImuParams)",
        low=0.0,
        low_open=True,
    )
    sigma_cam: float = parameter(
        math.radians(0.3),
        "rad",
        "camera noise assumed by the filter",
        "= CameraParams.noise",
        low=0.0,
        low_open=True,
    )
    lever_arm_m: float = parameter(
        PlantParams().L,
        "m",
        "contact to IMU distance L of the rigid-body acceleration in h_a (0: gravity only)",
        "= PlantParams.L, derived from the geometry (components/geometry.py)",
        low=0.0,
    )
    accel_gate: float = parameter(
        13.8,
        "1",
        "chi-square gate on the accelerometer innovation (0: accept every sample)",
        "chi-square, 2 degrees of freedom, 99.9 %",
        low=0.0,
    )
    gate_run: int = parameter(
        5,
        "1",
        "consecutive gated accelerometer samples after which they are accepted again",
        "design: 0.1 s at 50 Hz, shorter than any rest after an impact",
        low=0,
    )
    theta0: float = parameter(0.0, "rad", "initial estimate", "scenario")
    var_theta0: float = parameter(
        math.radians(5.0) ** 2, "rad2", "initial pitch variance", "assumed", low=0.0, low_open=True
    )
    var_bias0: float = parameter(
        0.03**2,
        "rad2/s2",
        "initial bias variance",
        "assumed: ICM-20948 offset spread",
        low=0.0,
        low_open=True,
    )


@dataclass(frozen=True)
class CameraOnlyParams(CameraOnlyFaultParams, FeedbackFilterParams):
    """Camera-only estimator, the paper's cases B and C, detecting a stale camera."""

    rate_hz: float = parameter(
        50.0, "Hz", "polling rate of the frame counter", "assumed", low=0.0, low_open=True
    )
    window: int = parameter(
        2,
        "1",
        "number of held camera samples in the least-squares velocity fit",
        "assumed: finite difference of the last two samples",
        low=2,
        high=50,
    )
    sigma_cam: float = parameter(
        math.radians(0.3),
        "rad",
        "camera noise, reported as var_theta",
        "= CameraParams.noise",
        low=0.0,
    )
    theta0: float = parameter(0.0, "rad", "estimate before the first frame", "scenario")
    velocity_window_s: float = parameter(
        0.1,
        "s",
        "omega_hat = (held theta now - held theta one window ago) / window; 0: fit over frames",
        "paper IV-B: the MPC differences the latest measurement at its own update (10 Hz)",
        low=0.0,
    )


@dataclass(frozen=True)
class ScheduleParams(Parameters):
    """When control starts, and the open-loop pre-actuation before it (paper IV-B)."""

    control_start_s: float = parameter(1.0, "s", "control starts", "paper IV-C: t = 1 s", low=0.0)
    preact_current: float = parameter(
        0.0,
        "A",
        "pre-actuation current on the diagonal pair",
        "paper IV-B: 0.3 A (90->30)",
        low=-1.0,
        high=1.0,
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
        0.03,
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
        "design: a tenth of the 10 deg/s reference rate, above the estimate's noise",
        low=0.0,
    )
    jitter_s: float = parameter(
        0.0,
        "s",
        "width of the uniform spread of the control period, [1/rate_hz, 1/rate_hz + jitter_s]",
        "paper II-D: 100-150 ms per iteration (jitter_s = 0.05 at 10 Hz)",
        low=0.0,
    )
    jitter_seed: int = parameter(3, "1", "seed of the control-period jitter", "scenario", low=0)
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
        low=-1.0,
        high=1.0,
    )
    rate_hz: float = parameter(
        100.0, "Hz", "switching-logic rate", "assumed (LabVIEW loop)", low=0.0, low_open=True
    )
