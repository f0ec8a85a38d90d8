"""Geometry and pitch kinematics of the capsule and the four-coil array.

Every length is in metres, every angle in radians. Values are the paper's
(section II-A and II-B) unless marked *derived* or *assumed*.

Coordinates (paper, section III-A)
----------------------------------
The pitch plane is the world plane {X, Z}: X tangential to the surface, Z normal
to it. The capsule pivots about its rolling contact point P, which is the origin
of the world frame. The pitch angle ``theta`` is measured counter-clockwise
(from +X towards +Z) from the horizontal, ``theta in [0, pi/2]``. The body axis
is ``e(theta) = [cos(theta), sin(theta)]``; a point at axial distance ``s`` from P
is at ``s * e(theta)``.

Contact model (assumed, from the paper's ``m g L cos(theta)``)
---------------------------------------------------------------
The paper writes gravity as ``m g L cos(theta)`` with L the contact-to-COM
distance, which puts the contact point on the body axis at the rear end face: the
compliant silicone (Shore 18) lets the rear rim sink so that the capsule pivots
about the centre of its rear face. The pivot is fixed in the world (no rolling
translation). Hence ``L = capsule_length / 2`` (symmetric mass distribution).

Coil array (paper, section II-B; interpretation assumed)
--------------------------------------------------------
The four cone tips lie on the diagonals of a 75.2 mm square in the pitch plane,
centred on the workspace centre W, each core axis pointing at W. The text
("front view", Fig. 2c) is ambiguous; this reading is the one for which the
paper's reported behaviour follows: a diagonal pair (coils 1 and 3) gives a field
along +45 deg at W that lifts the capsule from 0 deg to a gravity-balanced
equilibrium below 45 deg (near 30 deg), and all four coils give a vertical field
at W (the paper's "predominantly vertical field", used near upright).

Numbering: coil 1 upper right (+X, +Z), 2 upper left, 3 lower left, 4 lower right.
Polarity: a positive current magnetises a core in the direction of its axis that
has a positive Z component, so ``i1 = i3 > 0`` gives a field along +45 deg and
``i1 = i2 = i3 = i4 > 0`` a field along +Z at W.

The workspace centre W is *assumed* to be the capsule centre at theta = 45 deg,
the middle of the 0..90 deg sweep, so the capsule centre stays within about 10 mm of W
(the magnet centres 10-17 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

INCH = 0.0254
MU0 = 4e-7 * math.pi


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")


@dataclass(frozen=True)
class MagnetGeometry:
    """One N52 cylinder magnet (paper, section II-A).

    Parameters
    ----------
    diameter : float
        3/8 in = 9.525e-3 m (paper).
    length : float
        3/16 in = 4.7625e-3 m (paper).
    remanence : float
        Br, T. 1.45 T: typical N52 datasheet value (assumed; the paper gives the grade).
    density : float
        kg/m^3. 7500: sintered NdFeB datasheet value (assumed).
    """

    diameter: float = 3 / 8 * INCH
    length: float = 3 / 16 * INCH
    remanence: float = 1.45
    density: float = 7500.0

    def __post_init__(self) -> None:
        for name in ("diameter", "length", "remanence", "density"):
            _check_positive(f"MagnetGeometry.{name}", getattr(self, name))

    @property
    def volume(self) -> float:
        """Magnet volume, m^3."""
        return math.pi * (self.diameter / 2) ** 2 * self.length

    @property
    def mass(self) -> float:
        """Magnet mass, kg (derived: density * volume = 2.55 g)."""
        return self.density * self.volume

    @property
    def moment(self) -> float:
        """Dipole moment magnitude |m| = Br V / mu0, A m^2 (derived: 0.392 A m^2)."""
        return self.remanence * self.volume / MU0


@dataclass(frozen=True)
class CapsuleGeometry:
    """Capsule body and magnet placement (paper, section II-A).

    Parameters
    ----------
    length : float
        Total capsule length, m (26 mm, paper).
    diameter : float
        Outer diameter, m (12 mm, paper).
    mass : float
        m, total mass, kg (7.42 g, paper).
    end_clearance : float
        Axial clearance from each magnet's outer face to the capsule end, m (0.5 mm, paper).
    magnet : MagnetGeometry
        The two identical magnets, coaxial, same polarity, moment along +e(theta).
    """

    length: float = 26e-3
    diameter: float = 12e-3
    mass: float = 7.42e-3
    end_clearance: float = 0.5e-3
    magnet: MagnetGeometry = field(default_factory=MagnetGeometry)

    def __post_init__(self) -> None:
        for name in ("length", "diameter", "mass", "end_clearance"):
            _check_positive(f"CapsuleGeometry.{name}", getattr(self, name))
        if 2 * (self.end_clearance + self.magnet.length) >= self.length:
            raise ValueError("CapsuleGeometry: the two magnets do not fit in the capsule length")
        if self.magnet.diameter >= self.diameter:
            raise ValueError("CapsuleGeometry: magnet diameter must be below the capsule diameter")
        if 2 * self.magnet.mass >= self.mass:
            raise ValueError("CapsuleGeometry: the magnets weigh more than the capsule")

    @property
    def magnet_axial_positions(self) -> tuple[float, float]:
        """Axial distances s_1, s_2 of the magnet centres from the pivot P, m.

        Derived: ``s_1 = c + l_m/2`` and ``s_2 = length - c - l_m/2``; their inner faces are
        ``length - 2 (c + l_m)`` = 15.475 mm apart, as the paper states.
        """
        s1 = self.end_clearance + self.magnet.length / 2
        return (s1, self.length - s1)

    @property
    def com_distance(self) -> float:
        """L, contact point to centre of mass, m (derived: length/2 by symmetry = 13 mm)."""
        return self.length / 2

    @property
    def inertia_com(self) -> float:
        """Transverse moment of inertia about the centre of mass, kg m^2.

        Derived: the two magnets as solid cylinders ``m_m (3 r_m^2 + l_m^2)/12 + m_m s^2``
        at ``s = +-(s_2 - s_1)/2`` from the centre, the remaining mass (shell, PCBs, battery)
        as a uniform solid cylinder of the capsule's size ``m_r (3 R^2 + l^2) / 12``.
        """
        mm = self.magnet.mass
        rm = self.magnet.diameter / 2
        lm = self.magnet.length
        s1, s2 = self.magnet_axial_positions
        half = (s2 - s1) / 2
        magnets = 2 * (mm * (3 * rm**2 + lm**2) / 12 + mm * half**2)
        rest = (self.mass - 2 * mm) * (3 * (self.diameter / 2) ** 2 + self.length**2) / 12
        return magnets + rest

    @property
    def inertia_contact(self) -> float:
        """I_p, moment of inertia about the contact point, kg m^2 (derived, parallel axis).

        ``I_p = I_G + m L^2`` = 1.97e-6 kg m^2 with the defaults.
        """
        return self.inertia_com + self.mass * self.com_distance**2


@dataclass(frozen=True)
class CoilGeometry:
    """Coil, core and array geometry (paper, section II-B).

    Parameters
    ----------
    turns : int
        Turns per coil (1500, paper).
    wire_diameter : float
        Copper wire diameter, m (0.7 mm, paper).
    bobbin_inner_diameter, bobbin_outer_diameter, bobbin_length : float
        Winding window, m (20, 38, 100 mm, paper).
    cone_base_diameter, cone_tip_diameter, cone_height : float
        Conical pole piece, m (20, 10, 57 mm, paper).
    core_relative_permeability : float
        mu_r of the soft-iron core (1000, assumed: linear soft iron below saturation; at
        1 A the core is far from saturation).
    square_side : float
        Centre-to-centre spacing of the cone tips, m (75.2 mm, paper).
    workspace_center_theta : float
        The capsule pitch (rad) at which the capsule centre sits at the workspace centre W
        (assumed pi/4; see the module docstring).
    """

    turns: int = 1500
    wire_diameter: float = 0.7e-3
    bobbin_inner_diameter: float = 20e-3
    bobbin_outer_diameter: float = 38e-3
    bobbin_length: float = 100e-3
    cone_base_diameter: float = 20e-3
    cone_tip_diameter: float = 10e-3
    cone_height: float = 57e-3
    core_relative_permeability: float = 1000.0
    square_side: float = 75.2e-3
    workspace_center_theta: float = math.pi / 4

    def __post_init__(self) -> None:
        for name in (
            "wire_diameter",
            "bobbin_inner_diameter",
            "bobbin_outer_diameter",
            "bobbin_length",
            "cone_base_diameter",
            "cone_tip_diameter",
            "cone_height",
            "core_relative_permeability",
            "square_side",
        ):
            _check_positive(f"CoilGeometry.{name}", getattr(self, name))
        if not (isinstance(self.turns, int) and self.turns > 0):
            raise ValueError(f"CoilGeometry.turns must be a positive integer, got {self.turns!r}")
        if self.bobbin_outer_diameter <= self.bobbin_inner_diameter:
            raise ValueError("CoilGeometry: bobbin outer diameter must exceed the inner diameter")

    def mean_turn_length(self) -> float:
        """Mean length of one turn, m (derived: pi * (ID + OD) / 2)."""
        return math.pi * (self.bobbin_inner_diameter + self.bobbin_outer_diameter) / 2

    def resistance(self, resistivity: float = 1.72e-8) -> float:
        """Winding resistance R, ohm (derived from turns, mean turn and wire section; ~6 ohm)."""
        area = math.pi * (self.wire_diameter / 2) ** 2
        return resistivity * self.turns * self.mean_turn_length() / area


def workspace_center(capsule: CapsuleGeometry, coils: CoilGeometry) -> np.ndarray:
    """Workspace centre W in the world frame {X, Z}, m, shape (2,)."""
    th = coils.workspace_center_theta
    return capsule.com_distance * np.array([math.cos(th), math.sin(th)])


def coil_tip_positions(capsule: CapsuleGeometry, coils: CoilGeometry) -> np.ndarray:
    """Cone tip centres in the world frame, m, shape (4, 2), coils 1..4 (UR, UL, LL, LR)."""
    w = workspace_center(capsule, coils)
    h = coils.square_side / 2
    return w + h * np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


def coil_axes(capsule: CapsuleGeometry, coils: CoilGeometry) -> np.ndarray:
    """Unit magnetisation direction of each core for a positive current, shape (4, 2).

    Along the core axis, with a positive Z component (see the polarity convention).
    """
    tips = coil_tip_positions(capsule, coils) - workspace_center(capsule, coils)
    axes = tips / np.linalg.norm(tips, axis=1, keepdims=True)
    return axes * np.sign(axes[:, 1:2])


def body_axis(theta: float) -> np.ndarray:
    """e(theta), unit vector of the capsule axis in the world frame, shape (2,)."""
    return np.array([math.cos(theta), math.sin(theta)])


def magnet_positions(capsule: CapsuleGeometry, theta: float) -> np.ndarray:
    """World positions r_k(theta) = R(theta) r_bar_k of the magnet centres, m, shape (2, 2)."""
    e = body_axis(theta)
    return np.array([s * e for s in capsule.magnet_axial_positions])
