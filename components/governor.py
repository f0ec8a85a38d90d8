"""Parameters of the MPC's reference governor: the trajectory theta_r the MPC tracks
from a rest towards theta_ref (:meth:`components.controllers.MpcController.reference`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .base import Parameters, parameter


@dataclass(frozen=True)
class ReferenceParams(Parameters):
    """The governed ramp: its rate, its lead over the estimate, and when it is void."""

    ref_lead: float = parameter(
        math.radians(2.0),
        "rad",
        "largest lead of the reference over the pitch estimate (0: unbounded)",
        "design: a lift-off snap bounded by the lead stays within the settling band",
        low=0.0,
    )
    ref_rate: float = parameter(
        math.radians(10.0),
        "rad/s",
        "rate of the reference trajectory from the pitch estimate at rest to theta_ref (0: a step)",
        "design: a ramp corner at rate v leaves a residual v / w_n <= 0.6 deg for w_n >= 18 "
        "rad/s, a quarter of the settling band (docs/calibration.md)",
        low=0.0,
    )
    replan: float = parameter(
        math.radians(10.0),
        "rad",
        "an estimate this far from the reference trajectory voids it: a new one is planned "
        "from the next rest (0: never)",
        "design: beyond the ramp's tracking lag (10 deg/s behind the estimate's 1 Hz "
        "low-pass, about 3 deg, plus ref_lead); a fall or a knock, not a tracking error",
        low=0.0,
    )
