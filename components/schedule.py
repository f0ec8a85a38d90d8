"""The controllers' common schedule (paper IV-B) and their interface.

Every controller of the controller slot has the inputs ``theta_ref, theta_hat,
omega_hat, i1..i4`` and the outputs ``u1..u4`` (coil current commands, A), and follows
one schedule: zero command, then the open-loop pre-actuation of the diagonal pair
during ``[control_start_s - preact_duration_s, control_start_s)``, then control at its
own sample instants, each command published after its computation delay and held
until the next (or, with ``MpcParams.command_ramp``, ramped to over the period until
the next, so the coils see no staircase). The schedule
is evaluated at each communication point, so it is exact to the communication step
whatever the controller's own rate.
"""

from __future__ import annotations

import math
from collections import deque

from .actuation import TorqueMap, load_table
from .base import Block, JitteredClock, Port, SampleClock
from .dynamics import PitchModel
from .parameters import (
    DIAGONAL,
    THETA_REF,
    MpcParams,
    OnOffParams,
    PlantParams,
    ScheduleParams,
)

CONTROLLER_INPUTS = (
    Port("theta_ref", "rad", "pitch reference theta_ref", THETA_REF, display_unit="deg"),
    Port("theta_hat", "rad", "pitch estimate", display_unit="deg"),
    Port("omega_hat", "rad/s", "pitch-rate estimate"),
    *(Port(f"i{k}", "A", f"measured current of coil {k}") for k in range(1, 5)),
)
CONTROLLER_OUTPUTS = tuple(Port(f"u{k}", "A", f"current command of coil {k}") for k in range(1, 5))
COIL_COMMANDS = tuple(port.name for port in CONTROLLER_OUTPUTS)


def controller_model(
    params: MpcParams | OnOffParams, pattern: tuple[float, ...], tau_c: float
) -> PitchModel:
    """The controller's copy of the pitch model (its own alpha, c_theta, table).

    ``tau_c`` (s) is the current loop's time constant the model assumes; the on-off
    logic uses only the static moment balance, where it does not enter.
    """
    plant = PlantParams(alpha=params.alpha, c_theta=params.c_theta, table_path=params.table_path)
    return PitchModel.from_params(
        plant,
        pattern=(pattern[0], pattern[1], pattern[2], pattern[3]),
        tau_c=tau_c,
        torque_map=TorqueMap(load_table(params.table_path or None)),
    )


class ScheduledController(Block):
    """Pre-actuation, control start and a computation delay, shared by both controllers."""

    INPUTS = CONTROLLER_INPUTS
    OUTPUTS = CONTROLLER_OUTPUTS
    SAMPLE_RATE_ATTR = "rate_hz"

    params: ScheduleParams
    pattern: tuple[float, float, float, float]

    def _init_schedule(self, rate_hz: float, delay_s: float, jitter_s: float = 0.0) -> None:
        p = self.params
        self.clock = (
            JitteredClock(rate_hz, jitter_s, getattr(p, "jitter_seed", 0), p.control_start_s)
            if jitter_s > 0.0
            else SampleClock(rate_hz, phase_s=p.control_start_s)
        )
        self.one_period = delay_s < 0.0
        delay_s = 1.0 / rate_hz if self.one_period else delay_s
        self.delay_s = delay_s
        self.pending: deque[tuple[float, float, float]] = deque()
        self.command = 0.0
        self.ramp: tuple[tuple[float, ...], float, float] | None = None
        """(coil commands A at its start, from s, to s) of the ramp towards ``command``."""
        self.set_pattern_output(0.0, DIAGONAL)

    def check_target(
        self,
        t: float,
        reach: tuple[float, float],
        limit: float,
        authority: float | None = None,
    ) -> None:
        """Raise ValueError, naming the input, the time and the bounds, if ``theta_ref``
        is outside ``reach`` (rad): the pitches the controller's patterns hold stably
        with at most ``limit`` (A), keeping an equilibrium at every command up to
        ``authority`` (A) if given."""
        ref = self.u["theta_ref"]
        if not reach[0] - 1e-12 <= ref <= reach[1] + 1e-12:
            kept = (
                ""
                if authority is None
                else f", keeping an equilibrium at every command up to {authority:.2f} A,"
            )
            raise ValueError(
                f"{type(self).__name__}: input theta_ref = {math.degrees(ref):.2f} deg at "
                f"t = {t:.6f} s is beyond the coils' reach: its patterns hold a pitch stably "
                f"within {limit:.2f} A{kept} only from {math.degrees(reach[0]):.1f} to "
                f"{math.degrees(reach[1]):.1f} deg"
            )

    def set_pattern_output(self, value: float, pattern: tuple[float, ...]) -> None:
        """Write ``u_k = p_k * value``."""
        for k in range(4):
            self.y[f"u{k + 1}"] = pattern[k] * value

    def measured_current(self) -> float:
        """Pattern current i = (p . i_vec) / (p . p), A."""
        p = self.pattern
        num = sum(p[k] * self.u[f"i{k + 1}"] for k in range(4))
        return num / sum(pk * pk for pk in p)

    def _step(self, t: float, h: float) -> None:
        p = self.params
        for instant in self.clock.due(t, h):
            k = self.clock.k
            ready = self._publication(k, instant)
            # the instant the next command is published: where a ramp to this one ends
            after = self._publication(k + 1, self.clock.instant(k + 1))
            self.pending.append((ready, self.compute(instant), after))
        end = t + h
        ramped = getattr(p, "command_ramp", 0)
        while self.pending and self.pending[0][0] <= end + 1e-9:
            ready, self.command, after = self.pending.popleft()
            if ramped:  # from the coils' present commands to the new ones, by the next
                self.ramp = (tuple(self.y[name] for name in COIL_COMMANDS), ready, after)
        if end < p.control_start_s - p.preact_duration_s - 1e-9:
            self.set_pattern_output(0.0, DIAGONAL)
        elif end < p.control_start_s - 1e-9:
            self.set_pattern_output(p.preact_current, DIAGONAL)
        elif ramped and self.ramp is not None:
            self.set_ramp_output(end)
        else:
            self.set_pattern_output(self.command, self.pattern)

    def _publication(self, k: int, instant: float) -> float:
        """When the command computed at sample ``k`` (at ``instant``, s) is published, s."""
        # A one-period computation delay publishes at the next sample instant.
        if self.one_period and isinstance(self.clock, JitteredClock):
            return self.clock.instant(k + 1)
        return instant + self.delay_s

    def set_ramp_output(self, t: float) -> None:
        """Write the coil commands at ``t`` (s) on the straight line from the ones in
        force when the last command was published to ``p_k * command``, reached when
        the next command is published (``command_ramp``): a pattern that changes is
        ramped too."""
        start, t0, t1 = self.ramp  # type: ignore[misc]
        frac = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        for k, name in enumerate(COIL_COMMANDS):
            self.y[name] = start[k] + (self.pattern[k] * self.command - start[k]) * frac

    def compute(self, t: float) -> float:
        """Pattern current command from the inputs sampled at ``t``."""
        raise NotImplementedError
