"""Current drivers of the four coils (NI 9505, paper III-B and IV-A)."""

from __future__ import annotations

import math

from .base import Block, Port
from .parameters import DriverParams

_COMMANDS = ("u1", "u2", "u3", "u4")
_CURRENTS = ("i1", "i2", "i3", "i4")


class CurrentDriver(Block):
    """Four current channels.

    ``model = 0`` (paper III-B): first-order lag ``i' = (u_sat - i)/tau_c`` with the
    command saturated at ``+-i_max``; integrated exactly over the step (zero-order
    hold), so ``|i| <= i_max`` always.

    ``model = 1`` (higher fidelity): coil ``L di/dt = v - R i`` driven by a PI current
    loop ``v = K_p e + K_i int e`` with ``K_p = L/tau_c`` and ``K_i = R/tau_c`` (the
    loop then has the time constant tau_c while the supply does not saturate),
    ``|v| <= supply_v`` with anti-windup; the current is then limited by the supply
    (9 V / 6.1 ohm = 1.48 A) and the reference is saturated at ``+-i_max``.
    """

    INPUTS = tuple(Port(f"u{k}", "A", f"current command of coil {k}") for k in range(1, 5))
    OUTPUTS = tuple(Port(f"i{k}", "A", f"measured current of coil {k}") for k in range(1, 5))

    def __init__(self, params: DriverParams | None = None) -> None:
        super().__init__()
        self.params = params or DriverParams()
        self.reset()

    def reset(self) -> None:
        """Zero currents."""
        self.i = [0.0, 0.0, 0.0, 0.0]
        self.integ = [0.0, 0.0, 0.0, 0.0]
        for k in range(4):
            self.y[f"i{k + 1}"] = 0.0

    def _step(self, t: float, h: float) -> None:
        p = self.params
        if p.model == 0:
            decay = math.exp(-h / p.tau_c)
            u, i, i_max = self.u, self.i, p.i_max
            for k, name in enumerate(_COMMANDS):
                ref = min(max(u[name], -i_max), i_max)
                i[k] = ref + (i[k] - ref) * decay
        else:
            self._step_rl(h)
        y = self.y
        for k, name in enumerate(_CURRENTS):
            y[name] = self.i[k]

    def _step_rl(self, h: float) -> None:
        p = self.params
        n = max(1, math.ceil(h / p.substep_s - 1e-9))
        dt = h / n
        kp, ki = p.coil_l / p.tau_c, p.coil_r / p.tau_c
        decay = math.exp(-p.coil_r * dt / p.coil_l)
        for k in range(4):
            ref = min(max(self.u[f"u{k + 1}"], -p.i_max), p.i_max)
            i, integ = self.i[k], self.integ[k]
            for _ in range(n):
                err = ref - i
                v = kp * err + ki * integ
                if abs(v) >= p.supply_v:
                    v = math.copysign(p.supply_v, v)
                    if err * v <= 0.0:  # anti-windup: integrate only towards unsaturation
                        integ += err * dt
                else:
                    integ += err * dt
                # exact R-L response to the voltage held over dt
                i_inf = v / p.coil_r
                i = i_inf + (i - i_inf) * decay
            self.i[k], self.integ[k] = i, integ
