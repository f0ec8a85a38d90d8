"""Predicted settling time of a maneuver, from the lifted loop's decay rate and the initial deviation.

The lifted loop at theta_ref gives the decay rate sigma = -ln(rho_L) / T_L of its
slowest mode. A deviation e0 from theta_ref at the start of the linear regime falls
into the settling band b after ``ln(e0 / b) / sigma``, so a loop that is stable but
decays too slowly for the trial is predicted not to settle.

The initial deviation follows the controller's reference. With a governed reference
(``MpcParams.ref_rate > 0``) the pitch leaves its start at most ``ref_lead`` behind the
reference, and the reference reaches theta_ref after ``|theta_ref - theta_start| /
ref_rate``. On the way the loop passes through the operating points between the
two pitches; there the same deviation grows or decays at the local rate of the lifted
loop at that pitch (a frozen-time approximation: the reference moves slowly compared
with the pitch mode), so ``e0 = ref_lead * exp(-sum_k sigma(theta_k) dt_k)`` at the
end of the ramp. With a step reference (``ref_rate = 0``) e0 is the whole step. The
prediction is then ``t_ramp + max(0, ln(e0 / b)) / sigma`` from control start
(infinite for sigma <= 0), and the run settles within a trial if that plus the dwell
of the settling criterion fits before its end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from capsule_cosim.harness.analysis.lifted_loop import LiftedLoop, lifted_loop
from capsule_cosim.harness.analysis.loop_case import LoopCase
from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG, SETTLING_DWELL_S

PATH_STEP_DEG = 2.5
"""Largest pitch interval between the operating points of the path, deg."""
TRIAL_S = 20.0
"""Length of the paper's trials (IV-B), s."""


@dataclass(frozen=True)
class SettlingPrediction:
    """Predicted settling of one maneuver.

    Attributes
    ----------
    decay_rate : float
        sigma of the lifted loop at theta_ref, 1/s (<= 0: not decaying).
    theta_start : float
        Pitch the maneuver starts from, rad.
    ramp_time : float
        Time the reference takes to reach theta_ref, s (0 for a step).
    path_thetas : ndarray
        Operating points of the path, rad (empty for a step).
    path_decay_rates : ndarray
        sigma of the lifted loop at each of them, 1/s.
    path_gain : float
        Growth of a deviation along the path, ``exp(-sum sigma_k dt_k)``, 1.
    initial_deviation : float
        e0, the deviation from theta_ref when the reference has reached it, rad.
    band : float
        Settling band b, rad.
    settling_time : float
        Predicted settling time from control start, s (inf: never).
    """

    decay_rate: float
    theta_start: float
    ramp_time: float
    path_thetas: np.ndarray
    path_decay_rates: np.ndarray
    path_gain: float
    initial_deviation: float
    band: float
    settling_time: float

    def settles_within(
        self, trial_s: float, control_start_s: float, dwell_s: float = SETTLING_DWELL_S
    ) -> bool:
        """Whether a run of ``trial_s`` (s), controlled from ``control_start_s`` (s), settles.

        The settling criterion needs a final stretch of ``dwell_s`` (s) inside the band.
        """
        return control_start_s + self.settling_time + dwell_s <= trial_s + 1e-9


def path_operating_points(theta_start: float, theta_ref: float, step_deg: float) -> np.ndarray:
    """Midpoints (rad) of equal intervals of at most ``step_deg`` from start to reference."""
    span = abs(theta_ref - theta_start)
    n = max(1, math.ceil(math.degrees(span) / step_deg - 1e-9))
    edges = np.linspace(theta_start, theta_ref, n + 1)
    return 0.5 * (edges[:-1] + edges[1:])


def predict_settling(
    case: LoopCase,
    theta_start: float | None = None,
    lifted: LiftedLoop | None = None,
    band_deg: float = SETTLING_BAND_DEG,
    step_deg: float = PATH_STEP_DEG,
) -> SettlingPrediction:
    """Predicted settling time of the maneuver from ``theta_start`` to ``case.theta_ref``.

    Parameters
    ----------
    case : LoopCase
        The loop; its reference theta_ref, rad.
    theta_start : float, optional
        Pitch at rest at control start, rad (default: the plant's initial pitch).
    lifted : LiftedLoop, optional
        The lifted loop at theta_ref, if already built.
    band_deg : float
        Settling band, deg.
    step_deg : float
        Largest pitch interval between the path's operating points, deg.

    Raises
    ------
    ValueError
        If a pitch of the path has no equilibrium the controller can hold.
    """
    mpc = case.mpc
    start = case.plant.theta0 if theta_start is None else theta_start
    sigma = (lifted or lifted_loop(case)).decay_rate
    band = math.radians(band_deg)
    span = abs(case.theta_ref - start)
    thetas = np.zeros(0)
    rates = np.zeros(0)
    gain = 1.0
    if mpc.ref_rate > 0.0 and span > 0.0:
        ramp = span / mpc.ref_rate
        thetas = path_operating_points(start, case.theta_ref, step_deg)
        dt = ramp / len(thetas)
        rates = np.array([_decay_rate_at(case, float(th)) for th in thetas])
        gain = math.exp(-float(np.sum(rates)) * dt)
        e0 = (mpc.ref_lead if mpc.ref_lead > 0.0 else span) * gain
    else:
        ramp, e0 = 0.0, span
    if not sigma > 0.0:
        t = math.inf
    else:
        t = ramp + max(0.0, math.log(e0 / band)) / sigma if e0 > 0.0 else ramp
    return SettlingPrediction(
        decay_rate=sigma,
        theta_start=start,
        ramp_time=ramp,
        path_thetas=thetas,
        path_decay_rates=rates,
        path_gain=gain,
        initial_deviation=e0,
        band=band,
        settling_time=t,
    )


def _decay_rate_at(case: LoopCase, theta: float) -> float:
    """sigma (1/s) of the lifted loop linearised at the steady state of ``theta`` (rad)."""
    model = case.pitch_model()
    i0 = model.equilibrium_current(theta)
    if not (math.isfinite(i0) and 0.0 <= i0 <= case.mpc.u_max):
        raise ValueError(
            f"settling prediction: no equilibrium within [0, {case.mpc.u_max}] A at "
            f"{math.degrees(theta):.2f} deg on the path to theta_ref"
        )
    return lifted_loop(replace(case, theta_ref=theta)).decay_rate
