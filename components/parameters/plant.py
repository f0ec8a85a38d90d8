"""Parameters of the plant: the capsule's pitch dynamics and the current drivers,
and the excitation patterns (units and sources: :mod:`components.parameters`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..base import Parameters, parameter
from ..geometry import CapsuleGeometry, CoilGeometry

G = 9.81
"""Gravitational acceleration, m/s^2."""

DIAGONAL = (1.0, 0.0, 1.0, 0.0)
"""Diagonal excitation pattern (coils 1 and 3), paper section II-D mode (i)."""
VERTICAL = (1.0, 1.0, 1.0, 1.0)
"""Vertical excitation pattern (all four coils), paper section II-D mode (ii)."""
PATTERNS = {"diagonal": DIAGONAL, "vertical": VERTICAL}

MIN_SUBSTEP_S = 1e-6
"""Shortest integration sub-step a model accepts, s: a thousand sub-steps per 1 ms base
step, 500 times the plant's default work (``PlantParams.substep_s``, 0.5 ms), where RK4's error
is already 1.2e-6 deg (1.4e-7 deg at 0.25 ms); shorter ones would only make a step take
minutes."""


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
        "Greenwood-Tabor hysteresis); the paper's 'low inherent damping' (IV-C) "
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
        "derived: 1.2e-6 deg max error over a 10 s oscillation against solve_ivp, "
        "0.01 deg required (tests/test_plant.py); 0.25 ms cost 1.6x the time for 1.4e-7 deg; "
        "at least 1 us (MIN_SUBSTEP_S)",
        low=MIN_SUBSTEP_S,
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
        if not self.theta_min <= self.theta0 <= self.theta_max:
            # A start beyond a stop is no state of the capsule: refused, not moved.
            raise ValueError(
                f"PlantParams: theta0 = {self.theta0!r} rad is outside the stops "
                f"[theta_min, theta_max] = [{self.theta_min!r}, {self.theta_max!r}] rad"
            )

    @property
    def m(self) -> float:
        """m, kg (paper III-A: 7.42 g)."""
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
        "derived: 1500 turns x pi (20+38)/2 mm of 0.7 mm copper (CoilGeometry.resistance): "
        "6.108 ohm, rounded",
        low=0.0,
        low_open=True,
    )
    coil_l: float = parameter(
        0.18,
        "H",
        "coil inductance with its iron core",
        "derived: mu0 mu_eff N^2 A / l = 0.187 H with A the mean turn's section pi (29 mm)^2 / 4, "
        "l = 100 mm and mu_eff = 10 for an open core of aspect 5 (assumed); 0.18 H taken "
        "(L/R = 29.5 ms with coil_r)",
        low=0.0,
        low_open=True,
    )
    substep_s: float = parameter(
        2.5e-4,
        "s",
        "R-L model sub-step",
        "derived: tau_c / 120 (PI loop); at least 1 us (MIN_SUBSTEP_S)",
        low=MIN_SUBSTEP_S,
    )
