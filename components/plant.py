"""FEA-LUT pitch plant with hard stops (paper, section III-A)."""

from __future__ import annotations

import math
from collections.abc import Callable

from .base import Block, Port
from .dynamics import PitchModel, contact_acceleration, pitch_acceleration
from .parameters import G, PlantParams

REST_SPEED = 1e-3
"""rad/s: a rebound slower than this ends in rest at the stop (the native plant takes it
as ``PLANT_REST_SPEED``)."""


class Plant(Block):
    """Capsule pitch dynamics driven by four coil currents, with hard stops.

    The equations, the contact law at the stops and the outputs are :attr:`CONTRACT`,
    the text a plant swapped in from another tool must match (``docs/interface.md``).
    Derivation of I_p and L: see :class:`components.geometry.CapsuleGeometry`
    (``L = 13 mm``, ``I_p = I_G + m L^2 = 1.97e-6 kg m^2``).
    """

    CONTRACT = """\
**Dynamics.** `I_p theta'' = alpha sum_k i_k tau_k(theta) - m g L cos(theta) - c_theta theta'`
(`components.dynamics.pitch_rhs`), tau_k the FE table's per-ampere moment (not-a-knot
cubic spline over 0..90 deg), integrated by classical RK4 with `n = ceil(h / substep_s)`
equal sub-steps per communication step h and the currents held over the step.

**Contact law at theta_min (lying) and theta_max (upright)**, applied per sub-step:
1. at a stop with theta' = 0 and the net moment at rest pushing into it, the capsule
   rests: the sub-step is skipped (the stop carries the moment); it leaves when the
   net moment pulls it away;
2. after the RK4 update, a pitch beyond a stop is clamped to it and the rate reversed
   with restitution e: `theta' -> -e theta'` (an impact);
3. a rebound slower than `max(1e-3 rad/s, e / (1 - e) a dt)` ends in rest (theta' = 0),
   where a is the net angular acceleration into the stop at rest there and dt the
   sub-step (1e-3 rad/s alone for e >= 1): the clamp adds up to `a dt` of impact speed
   to a flight, so slower rebounds would repeat at that speed instead of dying out as
   the continuous bounces do in a finite time.

**Outputs**, at the end of the step: theta, omega = theta', and the specific force at
the capsule centre G = L e(theta) in body axes, `f_x = g sin(theta) - L theta'^2`
along the body axis and `f_z = g cos(theta) + L theta''` normal to it, with theta'' the
net acceleration at the output state (0 when resting on a stop).
"""
    """The plant's equations, contact law and outputs (Markdown), for ``docs/interface.md``."""

    INPUTS = tuple(Port(f"i{k}", "A", f"current of coil {k}") for k in range(1, 5))
    OUTPUTS = (
        Port("theta", "rad", "pitch angle from the horizontal", display_unit="deg"),
        Port("omega", "rad/s", "pitch rate"),
        Port("f_x", "m/s2", "specific force at the capsule centre, along the body axis"),
        Port("f_z", "m/s2", "specific force at the capsule centre, normal to the body axis", G),
    )

    def __init__(self, params: PlantParams | None = None, model: PitchModel | None = None) -> None:
        super().__init__()
        self.params = params or PlantParams()
        self.model = model or PitchModel.from_params(self.params)
        self.reset()

    def reset(self) -> None:
        """Initial pitch and rate from the parameters."""
        p = self.params
        self.theta = p.theta0
        self.omega = p.omega0
        self.acc = 0.0
        self.publish((0.0, 0.0, 0.0, 0.0))
        self._check_outputs("at the initial state (theta0, omega0)")

    def _acc_fn(self, moment: Callable[[float], float]) -> Callable[[float, float], float]:
        """theta'' (theta, omega) for the held currents, via :func:`pitch_acceleration`."""
        p, model = self.params, self.model
        lo, hi = p.theta_min, p.theta_max

        def acc(theta: float, omega: float) -> float:
            # RK stages may probe just past a stop: the table is read at the stop there.
            torque = moment(lo if theta < lo else hi if theta > hi else theta)
            return pitch_acceleration(theta, omega, torque, model)

        return acc

    def _pressed(self, acc: Callable[[float, float], float]) -> bool:
        """At a stop and at rest (the caller's test, cheap and inline on the hot path):
        True when the net moment (``acc``) pushes into the stop, which then holds it."""
        p = self.params
        held = contact_acceleration(self.theta, 0.0, acc(self.theta, 0.0), p.theta_min, p.theta_max)
        return held == 0.0

    def _rest_speed(self, acc: Callable[[float, float], float], stop: float, dt: float) -> float:
        """The rebound speed (rad/s) below which an impact at ``stop`` (rad) ends in rest:
        1e-3 rad/s, or ``e / (1 - e) a dt`` with ``a`` the net acceleration into the stop
        at rest there (``acc``) and ``dt`` the sub-step (s). Clamped at the end of a
        sub-step, a flight gains up to ``a dt`` of impact speed, so rebounds below that
        speed repeat instead of dying out; the continuous bounces end in a finite time,
        and this ends them where the sub-step can no longer resolve them."""
        e = self.params.restitution
        if e >= 1.0:
            return REST_SPEED  # elastic: the bounces do not die out
        a = acc(stop, 0.0)
        into = -a if stop == self.params.theta_min else a
        return max(REST_SPEED, e / (1.0 - e) * into * dt)

    def _step(self, t: float, h: float) -> None:
        u = self.u
        cur = (u["i1"], u["i2"], u["i3"], u["i4"])
        p = self.params
        n = max(1, math.ceil(h / p.substep_s - 1e-9))
        dt = h / n
        acc = self._acc_fn(self.model.torque_map.moment_function(cur))
        lo, hi = p.theta_min, p.theta_max
        for _ in range(n):
            # Resting: on a stop at rest, pressed into it.
            if self.omega == 0.0 and not lo < self.theta < hi and self._pressed(acc):
                continue
            th, om = self.theta, self.omega
            k1v = acc(th, om)
            k2x = om + 0.5 * dt * k1v
            k2v = acc(th + 0.5 * dt * om, k2x)
            k3x = om + 0.5 * dt * k2v
            k3v = acc(th + 0.5 * dt * k2x, k3x)
            k4x = om + dt * k3v
            k4v = acc(th + dt * k3x, k4x)
            th += dt / 6.0 * (om + 2 * k2x + 2 * k3x + k4x)
            om += dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
            if th < lo or th > hi:
                th = lo if th < lo else hi
                om = -p.restitution * om
                if abs(om) < self._rest_speed(acc, th, dt):
                    om = 0.0
            self.theta, self.omega = th, om
        self._publish(acc)
        if not math.isfinite(self.omega + self.acc + self.y["f_x"]):
            self._check_outputs(f"at t = {t + h!r} s")

    def _check_outputs(self, when: str) -> None:
        """Refuse outputs that are not finite, naming the state that gave them.

        A rate too large for the model (the centripetal term L omega^2 overflows) would
        otherwise reach the sensors as a non-finite input, and they would be blamed.
        """
        bad = {k: v for k, v in self.y.items() if not math.isfinite(v)}
        if bad or not math.isfinite(self.acc):
            shown = ", ".join(f"{k} = {v!r}" for k, v in bad.items()) or f"theta'' = {self.acc!r}"
            raise ValueError(
                f"{type(self).__name__}: outputs not finite {when}: {shown} "
                f"(theta = {self.theta!r} rad, omega = {self.omega!r} rad/s)"
            )

    def publish(self, currents: tuple[float, float, float, float]) -> None:
        """Outputs at the present state with the coil currents ``currents`` (A) flowing."""
        self._publish(self._acc_fn(self.model.torque_map.moment_function(currents)))

    def _publish(self, acc: Callable[[float, float], float]) -> None:
        """Outputs at the present state, with theta'' from ``acc`` (the held currents)."""
        th, om = self.theta, self.omega
        p = self.params
        resting = om == 0.0 and not p.theta_min < th < p.theta_max and self._pressed(acc)
        self.acc = 0.0 if resting else acc(th, om)
        L = p.L
        y = self.y
        y["theta"] = th
        y["omega"] = om
        y["f_x"] = G * math.sin(th) - L * om * om
        y["f_z"] = G * math.cos(th) + L * self.acc
