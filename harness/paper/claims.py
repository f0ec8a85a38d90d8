"""The paper's testable claims, evaluated from the ``metrics.json`` of a reproduction.

Every claim of the abstract, the results (V-C, V-D), the discussion (VI) and the
conclusion (VII) that the simulation can test is one :class:`ClaimSpec`: the claim in
the paper's words, where the paper states it, the criterion and the rule of
:mod:`capsule_cosim.harness.paper.rules` that decides it with the thresholds below.
Its verdict is computed from the metrics list only (one object per scenario with
``strategy``, ``maneuver`` and the metrics of ``capsule-cosim run``), never written by
hand.

A settling time not reached by the end of a run is a lower bound ("settled within the
trial" means settled at or before ``TRIAL_S - t0 - dwell``); a verdict that depends on
where in the interval the true value lies is *inconclusive* (run longer with
``--stop-time``). A ratio against a baseline that never settles is therefore a lower
bound. Overshoot, IAE and peak current accumulate over the run: over a run shorter than
the trial (or one that failed) they are lower bounds of the trial's, and a comparison of
them is inconclusive.

Tolerances on the paper's approximate figures are constants of this module, stated in
each claim's ``criterion``; the tests assert the claims from these objects.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from capsule_cosim.harness.paper import rules
from capsule_cosim.harness.paper.rules import (
    MANEUVERS,
    STRATEGIES,
    MetricsIndex,
    MissingScenarioError,
    Outcome,
    Rule,
)

__all__ = [
    "APPROX_TOL_S",
    "CLAIMS",
    "CURRENT_TOL_A",
    "FUSION_COST_MAX_S",
    "FUSION_S",
    "MANEUVERS",
    "MANEUVER_LABELS",
    "MPC_CAM30_S",
    "MPC_SETTLING_MAX_S",
    "NOT_TESTABLE",
    "PAPER_BEHAVIOUR",
    "PAPER_SETTLING",
    "SPEEDUP_MAX",
    "SPEEDUP_MIN",
    "STRATEGIES",
    "STRATEGY_LABELS",
    "TRIAL_S",
    "ClaimSpec",
    "MetricsIndex",
    "Outcome",
    "claim",
    "evaluate_claims",
]

STRATEGY_LABELS = {
    "onoff": "on-off (camera 30 Hz)",
    "mpc_cam30": "MPC, camera 30 Hz",
    "mpc_cam5": "MPC, camera 5 Hz",
    "mpc_ekf_cam1": "MPC + EKF, camera 1 Hz",
}
"""Short labels of the strategies for tables and legends."""
MANEUVER_LABELS = {"0to30": "0 -> 30 deg", "90to30": "90 -> 30 deg"}
"""Labels of the maneuvers."""

APPROX_TOL_S = 1.0
"""Slack on the paper's "approximately X s" settling times: pass if T <= X + 1 s."""
MPC_CAM30_S = 4.0
"""MPC with the 30 Hz camera: "about 4 s" (V-C, 0 -> 30 deg), "less than 4 s" (V-D), s."""
MPC_SETTLING_MAX_S = 6.0
"""Upper end of "MPC-based controllers ... within approximately 4-6 s" (VI-A, VII), s."""
FUSION_S = {"0to30": 6.0, "90to30": 5.0}
"""MPC + EKF with the 1 Hz camera: "about 6 s" (V-C) and "about 5 s" (V-D), s."""
TRIAL_S = 20.0
"""The paper's trial horizon, s: "more than 20 s" and "does not settle within the trial"."""
SPEEDUP_MIN = 3.0
"""Lower end of the paper's "three to five times faster settling"."""
SPEEDUP_MAX = 5.0
"""Upper end of the same (reported, not required: the paper's own ratio is a bound)."""
FUSION_COST_MAX_S = 2.5
"""Upper limit of the "modest increase (1-2 s)" in settling with fusion: 2 s + 0.5 s slack."""
CURRENT_TOL_A = 0.01
"""Slack on "without increasing actuation magnitude", A (1 % of the 1 A limit)."""

PAPER_SETTLING = {
    ("onoff", "0to30"): "> 20 s",
    ("onoff", "90to30"): "> 20 s",
    ("mpc_cam30", "0to30"): "≈ 4 s",
    ("mpc_cam30", "90to30"): "< 4 s",
    ("mpc_cam5", "0to30"): "does not settle",
    ("mpc_cam5", "90to30"): "does not settle",
    ("mpc_ekf_cam1", "0to30"): "≈ 6 s",
    ("mpc_ekf_cam1", "90to30"): "≈ 5 s",
}
"""The paper's reported settling times (V-C, V-D)."""
PAPER_BEHAVIOUR = {
    "onoff": "large overshoot, sustained lightly damped oscillation",
    "mpc_cam30": "fastest, minimal residual oscillation",
    "mpc_cam5": "unstable: large excursions, loss of regulation",
    "mpc_ekf_cam1": "stable, longer rise time, slightly more overshoot than 30 Hz",
}
"""The paper's qualitative description of each strategy (V-C, V-D, VI-C)."""

NOT_TESTABLE = (
    "the slew-rate and current limits are respected by the MPC (the metrics hold the "
    "driver currents, which the drivers saturate at 1 A themselves)",
    "the fused estimate has a longer rise time (rise time is not among the metrics)",
    "residual oscillations persist after convergence in every stable case",
    "the finite-element torque map and the hardware set-up (inputs of the simulation)",
)
"""Claims of the paper the simulation's metrics cannot decide."""


@dataclass(frozen=True)
class ClaimSpec:
    """One testable claim of the paper.

    Attributes
    ----------
    id : str
        Stable identifier.
    claim : str
        The claim in the paper's words (shortened).
    source : str
        Where the paper states it.
    criterion : str
        How it is decided from ``metrics.json``.
    evaluate : callable
        ``MetricsIndex -> Outcome``.
    per_maneuver : bool
        The claim holds in each maneuver on its own (its outcome has a verdict per
        maneuver); False for a claim comparing the maneuvers with each other.
    """

    id: str
    claim: str
    source: str
    criterion: str
    evaluate: Rule
    per_maneuver: bool = True


CLAIMS: tuple[ClaimSpec, ...] = (
    ClaimSpec(
        "mpc_faster_than_onoff",
        "MPC achieves about three to five times faster settling than on-off control",
        "abstract; VI-A; VII",
        f"settling-time ratio on-off / MPC (camera 30 Hz) >= {SPEEDUP_MIN:g} in both maneuvers "
        "(a lower bound when on-off does not settle within the run; the paper's own ratio "
        "is the bound > 20 s / 4-6 s)",
        rules.speedup("onoff", "mpc_cam30", SPEEDUP_MIN, SPEEDUP_MAX),
    ),
    ClaimSpec(
        "fusion_outperforms_onoff",
        "MPC with camera-IMU fusion (1 Hz camera) still outperforms on-off by a wide margin",
        "VI-C; VI-A ('MPC-based controllers ... three to five times')",
        f"settling-time ratio on-off / MPC + EKF (camera 1 Hz) >= {SPEEDUP_MIN:g} in both "
        "maneuvers (lower bound as above)",
        rules.speedup("onoff", "mpc_ekf_cam1", SPEEDUP_MIN, SPEEDUP_MAX),
    ),
    ClaimSpec(
        "mpc_less_oscillation",
        "MPC reduces oscillatory motion; on-off exhibits the largest overshoot",
        "abstract; V-C; VI-A; VII",
        "overshoot and IAE of MPC (camera 30 Hz) below those of on-off in both maneuvers",
        rules.below(
            "mpc_cam30",
            "onoff",
            (("overshoot_deg", "overshoot (deg)"), ("iae_deg_s", "IAE (deg s)")),
            TRIAL_S,
        ),
    ),
    ClaimSpec(
        "onoff_over_20s",
        "on-off control requires more than 20 s to settle",
        "V-C; V-D; VI-A; VII",
        f"on-off not settled by t = {TRIAL_S:g} s (settle instant t0 + T > {TRIAL_S:g} s) "
        "in both maneuvers",
        rules.within_trial("onoff", settles=False, trial_s=TRIAL_S),
    ),
    ClaimSpec(
        "mpc_cam30_about_4s",
        "MPC with 30 Hz camera feedback settles in about 4 s (0->30) and less than 4 s (90->30)",
        "V-C; V-D",
        f"MPC (camera 30 Hz) settling time <= {MPC_CAM30_S:g} s + {APPROX_TOL_S:g} s in both "
        "maneuvers",
        rules.settles_within(("mpc_cam30",), {m: MPC_CAM30_S + APPROX_TOL_S for m in MANEUVERS}),
    ),
    ClaimSpec(
        "mpc_settles_4to6s",
        "MPC-based controllers reach the +-2.5 deg band within approximately 4-6 s",
        "VI-A; VII",
        f"settling time of MPC (camera 30 Hz) and MPC + EKF (camera 1 Hz) <= "
        f"{MPC_SETTLING_MAX_S:g} s + {APPROX_TOL_S:g} s in both maneuvers",
        rules.settles_within(
            ("mpc_cam30", "mpc_ekf_cam1"),
            {m: MPC_SETTLING_MAX_S + APPROX_TOL_S for m in MANEUVERS},
        ),
    ),
    ClaimSpec(
        "fusion_about_6s_5s",
        "MPC with fusion and 1 Hz camera settles at about 6 s (0->30) and 5 s (90->30)",
        "V-C; V-D",
        f"MPC + EKF (camera 1 Hz) settling time <= {FUSION_S['0to30']:g} s + "
        f"{APPROX_TOL_S:g} s (0to30) and <= {FUSION_S['90to30']:g} s + {APPROX_TOL_S:g} s "
        "(90to30)",
        rules.settles_within(("mpc_ekf_cam1",), {m: FUSION_S[m] + APPROX_TOL_S for m in MANEUVERS}),
    ),
    ClaimSpec(
        "mpc_cam30_fastest",
        "MPC with camera-only feedback at 30 Hz achieves the fastest convergence",
        "V-C; V-D",
        "settling time of MPC (camera 30 Hz) below every other strategy's in both maneuvers",
        rules.fastest("mpc_cam30"),
    ),
    ClaimSpec(
        "mpc_cam5_does_not_settle",
        "camera-only feedback at 5 Hz does not settle (fails to stabilize the system)",
        "V-C; V-D; VI-B",
        f"MPC (camera 5 Hz) not settled by t = {TRIAL_S:g} s in both maneuvers",
        rules.within_trial("mpc_cam5", settles=False, trial_s=TRIAL_S),
    ),
    ClaimSpec(
        "fusion_cam1_stable",
        "fusing the IMU with a camera reduced to 1 Hz enables stable closed-loop pitch control",
        "abstract; V-C; V-D; VI-C; VII",
        f"MPC + EKF (camera 1 Hz) settles within the {TRIAL_S:g} s trial in both maneuvers",
        rules.within_trial("mpc_ekf_cam1", settles=True, trial_s=TRIAL_S),
    ),
    ClaimSpec(
        "fusion_costs_1to2s",
        "fusion with a 1 Hz camera costs only a modest 1-2 s of settling relative to 30 Hz",
        "VI-C (V-C: 6 vs 4 s; V-D: 5 vs < 4 s)",
        f"settling time of MPC + EKF minus that of MPC (camera 30 Hz) in [0, "
        f"{FUSION_COST_MAX_S:g}] s in both maneuvers",
        rules.settling_cost("mpc_ekf_cam1", "mpc_cam30", FUSION_COST_MAX_S),
    ),
    ClaimSpec(
        "fusion_more_overshoot",
        "the fused-estimate response shows slightly increased overshoot compared to 30 Hz vision",
        "VI-C",
        "overshoot of MPC + EKF (camera 1 Hz) >= that of MPC (camera 30 Hz) in both maneuvers",
        rules.at_least(
            "mpc_ekf_cam1",
            "mpc_cam30",
            "overshoot_deg",
            "overshoot (deg), 30 Hz vs fusion",
            TRIAL_S,
        ),
    ),
    ClaimSpec(
        "no_larger_current",
        "the improvements are achieved without increasing actuation magnitude",
        "VII; VI-A",
        f"peak coil current of MPC (camera 30 Hz) and MPC + EKF <= that of on-off + "
        f"{CURRENT_TOL_A:g} A in both maneuvers",
        rules.no_larger(
            ("mpc_cam30", "mpc_ekf_cam1"),
            "onoff",
            "peak_current_a",
            CURRENT_TOL_A,
            "peak current (A)",
            TRIAL_S,
        ),
    ),
    ClaimSpec(
        "ordering_consistent",
        "the relative ordering of convergence speed across strategies is the same for both maneuvers",
        "V-D",
        "every pair of strategies ordered by settling time in both maneuvers is ordered the "
        "same way (pairs unsettled in both are not ordered)",
        rules.consistent_ordering,
        per_maneuver=False,
    ),
)
"""Every testable claim, in the order of the paper."""


def claim(claim_id: str) -> ClaimSpec:
    """The claim with id ``claim_id`` (KeyError naming it if there is none)."""
    for c in CLAIMS:
        if c.id == claim_id:
            return c
    raise KeyError(f"no claim {claim_id!r}; known: {', '.join(c.id for c in CLAIMS)}")


def evaluate_claims(
    metrics: Iterable[Mapping[str, Any]], claims: Sequence[ClaimSpec] = CLAIMS
) -> list[dict[str, Any]]:
    """The ``claims.json`` content: one object per claim, computed from ``metrics``.

    Parameters
    ----------
    metrics : iterable of mapping
        The ``metrics.json`` list.
    claims : sequence of ClaimSpec
        The claims to evaluate.

    Returns
    -------
    list of dict
        ``id``, ``claim``, ``source``, ``criterion``, ``simulated`` (per maneuver),
        ``figure`` (one line), ``status`` (pass, fail, inconclusive), ``passed`` (bool)
        and ``notes``.
    """
    ix = MetricsIndex(metrics)
    out = []
    for c in claims:
        try:
            res = c.evaluate(ix)
        except MissingScenarioError as exc:
            res = Outcome("inconclusive", {}, "not run", [f"scenario {exc.args[0]} not run"])
        out.append(
            {
                "id": c.id,
                "claim": c.claim,
                "source": c.source,
                "criterion": c.criterion,
                "simulated": res.simulated,
                "figure": res.figure,
                "status": res.status,
                "passed": res.status == "pass",
                "notes": list(dict.fromkeys(res.notes)),
            }
        )
    return out
