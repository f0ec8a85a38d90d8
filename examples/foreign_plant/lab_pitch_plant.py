"""A capsule pitch plant written by another lab: a plain pythonfmu script.

It knows nothing of capsule-cosim (it imports pythonfmu, numpy and scipy only) and is
built with pythonfmu's own builder::

    python -m pythonfmu build -f lab_pitch_plant.py

The lab's model of the capsule on the silicone surface, driven by four coil currents::

    I theta'' = sum_k i_k tau_k(theta) - m g L cos(theta) - c theta'

with hard stops at 0 deg (lying) and 90 deg (upright): the capsule rests on a stop
while the net moment pushes into it and rebounds with restitution ``e`` on impact.
``tau_k(theta)`` is the lab's table of per-ampere pitch moments, every 5 deg,
interpolated by a natural cubic spline; here it holds the values of capsule-cosim's FE
table to four digits, so the two plants can be compared. The state is integrated by
fixed-step RK4 over each communication step with the currents held.

Variables: inputs ``i1..i4`` (A), outputs ``theta`` (rad), ``omega`` (rad/s) and the
specific force at the capsule centre ``f_x``, ``f_z`` (m/s^2, body axes), the
names the capsule-cosim plant slot expects. pythonfmu declares no units.
"""

import math

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial
from scipy.interpolate import CubicSpline

G = 9.81  # m/s^2
MASS = 7.42e-3  # kg, the capsule with its two magnets
COM = 0.013  # m, contact point to centre of mass (and to the capsule centre)
INERTIA = 1.9659e-6  # kg m^2, about the contact point

# theta (deg), per-ampere pitch moment of coils 1..4 (N m/A)
TORQUE_TABLE = (
    (0, 1.4352e-03, 6.0451e-04, 5.9211e-04, 2.2428e-03),
    (5, 1.4459e-03, 6.5699e-04, 5.2258e-04, 2.2061e-03),
    (10, 1.4244e-03, 7.1191e-04, 4.5625e-04, 2.1223e-03),
    (15, 1.3633e-03, 7.7075e-04, 3.9171e-04, 2.0106e-03),
    (20, 1.2552e-03, 8.3482e-04, 3.2784e-04, 1.8845e-03),
    (25, 1.0949e-03, 9.0538e-04, 2.6370e-04, 1.7539e-03),
    (30, 8.8109e-04, 9.8336e-04, 1.9887e-04, 1.6240e-03),
    (35, 6.1924e-04, 1.0695e-03, 1.3332e-04, 1.4984e-03),
    (40, 3.1963e-04, 1.1643e-03, 6.6858e-05, 1.3795e-03),
    (45, -1.6170e-07, 1.2675e-03, 1.3177e-08, 1.2679e-03),
    (50, -3.1989e-04, 1.3790e-03, -6.6846e-05, 1.1646e-03),
    (55, -6.1919e-04, 1.4981e-03, -1.3327e-04, 1.0699e-03),
    (60, -8.8144e-04, 1.6234e-03, -1.9895e-04, 9.8361e-04),
    (65, -1.0951e-03, 1.7534e-03, -2.6373e-04, 9.0570e-04),
    (70, -1.2554e-03, 1.8840e-03, -3.2784e-04, 8.3509e-04),
    (75, -1.3633e-03, 2.0101e-03, -3.9167e-04, 7.7098e-04),
    (80, -1.4244e-03, 2.1215e-03, -4.5627e-04, 7.1208e-04),
    (85, -1.4458e-03, 2.2054e-03, -5.2268e-04, 6.5721e-04),
    (90, -1.4352e-03, 2.2421e-03, -5.9216e-04, 6.0471e-04),
)


class LabPitchPlant(Fmi2Slave):
    """Capsule pitch dynamics of the other lab (moment table, hard stops, RK4)."""

    author = "another lab"
    description = "capsule pitch plant: moment table, hard stops at 0 and 90 deg, RK4"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        table = np.array(TORQUE_TABLE)
        self.moment = CubicSpline(np.radians(table[:, 0]), table[:, 1:], bc_type="natural")
        self.theta_min, self.theta_max = 0.0, math.pi / 2
        # parameters
        self.theta0 = 0.0
        self.omega0 = 0.0
        self.c_theta = 2.0e-7
        self.restitution = 0.2
        self.substep_s = 2.5e-4
        # inputs and outputs
        self.i1 = self.i2 = self.i3 = self.i4 = 0.0
        self.theta = self.omega = self.f_x = 0.0
        self.f_z = G
        self.started = False
        fixed = {"causality": Fmi2Causality.parameter, "variability": Fmi2Variability.fixed}
        for name, text in (
            ("theta0", "initial pitch, rad"),
            ("omega0", "initial pitch rate, rad/s"),
            ("c_theta", "viscous contact damping, N m s/rad"),
            ("restitution", "coefficient of restitution at the stops"),
            ("substep_s", "RK4 step, s"),
        ):
            self.register_variable(Real(name, description=text, initial=Fmi2Initial.exact, **fixed))
        for k in range(1, 5):
            self.register_variable(
                Real(f"i{k}", causality=Fmi2Causality.input, description=f"coil {k} current, A")
            )
        for name, text in (
            ("theta", "pitch angle, rad"),
            ("omega", "pitch rate, rad/s"),
            ("f_x", "specific force at the centre along the body axis, m/s^2"),
            ("f_z", "specific force at the centre normal to the body axis, m/s^2"),
        ):
            self.register_variable(
                Real(
                    name,
                    causality=Fmi2Causality.output,
                    variability=Fmi2Variability.continuous,
                    initial=Fmi2Initial.exact,
                    description=text,
                )
            )

    def acceleration(self, theta, omega, currents):
        """theta'' (rad/s^2) in free flight, the moment table read within the stops."""
        th = min(max(theta, self.theta_min), self.theta_max)
        magnetic = float(np.dot(self.moment(th), currents))
        gravity = MASS * G * COM * math.cos(theta)
        return (magnetic - gravity - self.c_theta * omega) / INERTIA

    def resting(self, currents):
        """On a stop, at rest, with the net moment pushing into it."""
        if self.omega != 0.0:
            return False
        acc = self.acceleration(self.theta, 0.0, currents)
        return (self.theta <= self.theta_min and acc <= 0.0) or (
            self.theta >= self.theta_max and acc >= 0.0
        )

    def publish(self, currents):
        acc = 0.0 if self.resting(currents) else self.acceleration(self.theta, self.omega, currents)
        self.f_x = G * math.sin(self.theta) - COM * self.omega**2
        self.f_z = G * math.cos(self.theta) + COM * acc

    def exit_initialization_mode(self):
        self.theta = min(max(self.theta0, self.theta_min), self.theta_max)
        self.omega = self.omega0
        self.publish(np.zeros(4))
        self.started = True

    def do_step(self, current_time, step_size):
        if not self.started:
            self.exit_initialization_mode()
        currents = np.array([self.i1, self.i2, self.i3, self.i4])
        n = max(1, math.ceil(step_size / self.substep_s - 1e-9))
        dt = step_size / n
        for _ in range(n):
            if self.resting(currents):
                continue
            th, om = self.theta, self.omega
            k1 = self.acceleration(th, om, currents)
            k2 = self.acceleration(th + 0.5 * dt * om, om + 0.5 * dt * k1, currents)
            k3 = self.acceleration(
                th + 0.5 * dt * (om + 0.5 * dt * k1), om + 0.5 * dt * k2, currents
            )
            k4 = self.acceleration(th + dt * (om + 0.5 * dt * k2), om + dt * k3, currents)
            th += dt * (om + dt * (k1 + k2 + k3) / 6.0)
            om += dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
            if th < self.theta_min or th > self.theta_max:
                th = self.theta_min if th < self.theta_min else self.theta_max
                om = -self.restitution * om
                if abs(om) < 1e-3:
                    om = 0.0
            self.theta, self.omega = th, om
        self.publish(currents)
        return True
