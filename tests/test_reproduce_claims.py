"""The paper's claims: the rules on hand-written metrics, and every claim on the real runs.

The first tests feed :func:`capsule_cosim.harness.paper.claims.evaluate_claims`
hand-written metrics lists that hit pass, fail and inconclusive, and put values on
either side of each threshold of :mod:`capsule_cosim.harness.paper.claims`. The tests
at the end evaluate every :class:`~capsule_cosim.harness.paper.claims.ClaimSpec`, in
each maneuver, on the metrics of the default reproduction (the eight scenarios over the
20 s trial, run once per session by the ``paper_reproduction`` fixture of
``conftest.py``); they pass or fail with the calibration of ``components/parameters/``.
The claims the calibrated model does not reproduce are strict xfails stating the
deviation.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from capsule_cosim.harness.paper.claims import (
    APPROX_TOL_S,
    CLAIMS,
    CURRENT_TOL_A,
    FUSION_COST_MAX_S,
    FUSION_S,
    MANEUVERS,
    MPC_CAM30_S,
    MPC_SETTLING_MAX_S,
    SPEEDUP_MIN,
    STRATEGIES,
    TRIAL_S,
    ClaimSpec,
    MetricsIndex,
    claim,
    evaluate_claims,
)
from capsule_cosim.harness.paper.reproduce import Reproduction
from capsule_cosim.harness.paper.rules import combine

T0 = 1.0
"""Control start of the hand-written metrics, s."""
DWELL = 1.0
"""Settling dwell of the hand-written metrics, s."""
UNSETTLED_BOUND = TRIAL_S - T0 - DWELL
"""What a 20 s run shows of a scenario that has not settled: T > this, s."""

PAPER_LIKE = {
    # strategy: (settling 0to30, settling 90to30, overshoot, iae, peak current);
    # the paper's figures (V-C, V-D), None for "does not settle"
    "onoff": (None, None, 20.0, 300.0, 0.80),
    "mpc_cam30": (4.0, 3.5, 5.0, 40.0, 0.70),
    "mpc_cam5": (None, None, 30.0, 500.0, 1.00),
    "mpc_ekf_cam1": (6.0, 5.0, 7.0, 60.0, 0.75),
}


def metric(
    strategy: str,
    maneuver: str,
    ts: float | None,
    overshoot: float = 5.0,
    iae: float = 50.0,
    peak: float = 0.7,
    stop: float = TRIAL_S,
) -> dict[str, Any]:
    """One metrics.json object, as ``capsule-cosim reproduce`` writes it."""
    return {
        "scenario": f"{strategy}_{maneuver}",
        "strategy": strategy,
        "maneuver": maneuver,
        "backend": "inprocess",
        "settling_time_s": ts,
        "settled": ts is not None,
        "overshoot_deg": overshoot,
        "iae_deg_s": iae,
        "peak_current_a": peak,
        "estimate_rms_deg": 1.0,
        "final_theta_deg": 30.0,
        "target_deg": 30.0,
        "control_start_s": T0,
        "settling_band_deg": 2.5,
        "settling_dwell_s": DWELL,
        "stop_time_s": stop,
        "completed": True,
        "error": None,
    }


def paper_like(stop: float = TRIAL_S, **changes: tuple[Any, ...]) -> list[dict[str, Any]]:
    """Metrics matching the paper's figures; ``changes`` replaces a strategy's tuple."""
    table = {**PAPER_LIKE, **changes}
    out = []
    for s in STRATEGIES:
        ts0, ts1, ov, iae, peak = table[s]
        for m, ts in zip(MANEUVERS, (ts0, ts1), strict=True):
            out.append(metric(s, m, ts, ov, iae, peak, stop=stop))
    return out


def by_id(claims: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Claims keyed by id."""
    return {c["id"]: c for c in claims}


def status(claim_id: str, metrics: list[dict[str, Any]], maneuver: str | None = None) -> str:
    """The verdict of one claim, overall or in one maneuver."""
    outcome = claim(claim_id).evaluate(MetricsIndex(metrics))
    return outcome.status if maneuver is None else outcome.by_maneuver[maneuver]


def test_every_claim_passes_on_paper_figures() -> None:
    """The paper's own figures pass every claim, in each maneuver."""
    claims = evaluate_claims(paper_like())
    assert [c["id"] for c in claims] == [c.id for c in CLAIMS]
    failing = {c["id"]: c["figure"] for c in claims if c["status"] != "pass"}
    assert not failing
    for c in claims:
        assert c["passed"] is True
        assert set(c) >= {"claim", "source", "criterion", "simulated", "figure", "notes"}
    for spec in CLAIMS:
        outcome = spec.evaluate(MetricsIndex(paper_like()))
        expected = dict.fromkeys(MANEUVERS, "pass") if spec.per_maneuver else {}
        assert outcome.by_maneuver == expected, spec.id
    json.dumps(claims, allow_nan=False)  # JSON without infinities


def test_speedup_is_a_lower_bound_when_onoff_never_settles() -> None:
    """An unsettled baseline gives a lower bound on the ratio: the run's time after
    control start less the dwell (it might enter the band for good that late)."""
    c = by_id(evaluate_claims(paper_like()))["mpc_faster_than_onoff"]
    sim = c["simulated"]["0to30"]
    mpc = PAPER_LIKE["mpc_cam30"][0]
    assert sim["ratio"] == {"value": pytest.approx(UNSETTLED_BOUND / mpc), "bound": "lower"}
    assert sim["onoff_settling_time_s"] == {"value": UNSETTLED_BOUND, "bound": "lower"}
    assert any("lower bound" in n for n in c["notes"])
    # an MPC so slow that the bound falls below the required ratio cannot decide:
    # inconclusive, not fail
    slow = UNSETTLED_BOUND / SPEEDUP_MIN + APPROX_TOL_S
    c = by_id(evaluate_claims(paper_like(mpc_cam30=(slow, slow, 5.0, 40.0, 0.7))))
    assert c["mpc_faster_than_onoff"]["status"] == "inconclusive"
    assert any("--stop-time" in n for n in c["mpc_faster_than_onoff"]["notes"])
    assert c["mpc_cam30_about_4s"]["status"] == "fail"


def test_claims_fail_on_contrary_metrics() -> None:
    """Metrics contradicting the paper fail every claim."""
    metrics = paper_like(
        onoff=(12.0, 15.0, 3.0, 30.0, 0.5),  # on-off settles, little overshoot, less current
        mpc_cam30=(8.0, 9.0, 10.0, 80.0, 0.9),
        mpc_cam5=(6.0, None, 30.0, 500.0, 1.0),  # 5 Hz settles in 0to30
        mpc_ekf_cam1=(None, None, 2.0, 60.0, 0.75),  # fusion unstable
    )
    c = by_id(evaluate_claims(metrics))
    for cid in (
        "mpc_faster_than_onoff",  # 12/8 = 1.5
        "fusion_outperforms_onoff",
        "mpc_less_oscillation",
        "onoff_over_20s",
        "mpc_cam30_about_4s",
        "mpc_settles_4to6s",
        "fusion_about_6s_5s",
        "mpc_cam30_fastest",  # 5 Hz faster in 0to30
        "mpc_cam5_does_not_settle",
        "fusion_cam1_stable",
        "fusion_costs_1to2s",  # fusion > 18 s vs 8 s
        "fusion_more_overshoot",
        "no_larger_current",
        "ordering_consistent",  # 5 Hz < 30 Hz in 0to30, > in 90to30
    ):
        assert c[cid]["status"] == "fail", (cid, c[cid]["figure"])
        assert c[cid]["passed"] is False
    # the verdict per maneuver: 5 Hz settles in 0to30 only
    assert status("mpc_cam5_does_not_settle", metrics, "0to30") == "fail"
    assert status("mpc_cam5_does_not_settle", metrics, "90to30") == "pass"


def test_verdict_combines_the_maneuvers() -> None:
    """A per-maneuver claim's verdict is the combination of its maneuvers' verdicts."""
    cases = [
        paper_like(),
        paper_like(stop=4.0),
        paper_like(mpc_cam30=(4.0, 9.0, 5.0, 40.0, 0.7)),
        paper_like(mpc_ekf_cam1=(None, 5.0, 7.0, 60.0, 0.75)),
    ]
    for metrics in cases:
        for spec in CLAIMS:
            outcome = spec.evaluate(MetricsIndex(metrics))
            if spec.per_maneuver:
                assert set(outcome.by_maneuver) == set(MANEUVERS), spec.id
                assert outcome.status == combine(outcome.by_maneuver.values()), spec.id
            else:
                assert outcome.by_maneuver == {}, spec.id


@pytest.mark.parametrize(
    ("claim_id", "strategy", "paper_s"),
    [
        ("mpc_cam30_about_4s", "mpc_cam30", MPC_CAM30_S),
        ("mpc_settles_4to6s", "mpc_ekf_cam1", MPC_SETTLING_MAX_S),
        ("fusion_about_6s_5s", "mpc_ekf_cam1", FUSION_S["0to30"]),
    ],
)
def test_approximate_settling_has_the_stated_slack(
    claim_id: str, strategy: str, paper_s: float
) -> None:
    """'About X s' passes up to X + APPROX_TOL_S and fails beyond (0to30)."""
    row = list(PAPER_LIKE[strategy])
    row[0] = paper_s + APPROX_TOL_S
    assert status(claim_id, paper_like(**{strategy: tuple(row)}), "0to30") == "pass"
    row[0] = paper_s + APPROX_TOL_S + 0.01
    assert status(claim_id, paper_like(**{strategy: tuple(row)}), "0to30") == "fail"


def test_fusion_cost_limit() -> None:
    """Fusion settling 0 to FUSION_COST_MAX_S later than 30 Hz vision passes; more, or
    earlier, fails."""
    mpc = PAPER_LIKE["mpc_cam30"][0]
    ekf = PAPER_LIKE["mpc_ekf_cam1"]
    for later, expected in ((FUSION_COST_MAX_S, "pass"), (FUSION_COST_MAX_S + 0.01, "fail")):
        metrics = paper_like(mpc_ekf_cam1=(mpc + later, *ekf[1:]))
        assert status("fusion_costs_1to2s", metrics, "0to30") == expected, later
    metrics = paper_like(mpc_ekf_cam1=(mpc - 0.01, *ekf[1:]))
    assert status("fusion_costs_1to2s", metrics, "0to30") == "fail"


def test_current_slack() -> None:
    """MPC peak current up to CURRENT_TOL_A above on-off passes; more fails."""
    onoff = PAPER_LIKE["onoff"][4]
    for extra, expected in ((CURRENT_TOL_A * 0.9, "pass"), (CURRENT_TOL_A * 1.1, "fail")):
        row = (*PAPER_LIKE["mpc_cam30"][:4], onoff + extra)
        assert status("no_larger_current", paper_like(mpc_cam30=row)) == expected, extra


def test_short_runs_are_inconclusive_not_passing() -> None:
    """A 4 s run cannot show that something does not settle within the 20 s trial."""
    short = [
        metric(s, m, None if s != "mpc_cam30" else 1.5, stop=4.0)
        for s in STRATEGIES
        for m in MANEUVERS
    ]
    c = by_id(evaluate_claims(short))
    for cid in ("onoff_over_20s", "mpc_cam5_does_not_settle", "fusion_cam1_stable"):
        assert c[cid]["status"] == "inconclusive", cid
    assert c["mpc_cam30_about_4s"]["status"] == "pass"
    # 30 Hz settles at 1.5 s; the others have not by 2 s (3 s after control start less
    # the 1 s dwell): the fastest for sure
    assert c["mpc_cam30_fastest"]["status"] == "pass"


ACCUMULATED = ("mpc_less_oscillation", "fusion_more_overshoot", "no_larger_current")
"""The claims that compare a metric accumulated over the run (overshoot, IAE, peak)."""


def test_accumulated_metrics_of_a_short_run_are_inconclusive() -> None:
    """Overshoot, IAE and peak current over a 2 s run are lower bounds of the trial's:
    neither a pass nor a fail follows from them; over the trial the same figures decide."""
    for cid in ACCUMULATED:
        assert status(cid, paper_like()) == "pass", cid
        assert status(cid, paper_like(stop=2.0)) == "inconclusive", cid
    more = (4.0, 3.5, 30.0, 500.0, 2.0)  # camera 30 Hz above on-off in all three
    for cid in ("mpc_less_oscillation", "no_larger_current"):
        assert status(cid, paper_like(mpc_cam30=more)) == "fail", cid
        assert status(cid, paper_like(2.0, mpc_cam30=more)) == "inconclusive", cid
    c = by_id(evaluate_claims(paper_like(stop=2.0)))
    assert "over runs shorter than the 20 s trial: lower bounds" in c["no_larger_current"]["figure"]


def test_an_unfinished_run_or_a_missing_value_is_inconclusive_for_a_comparison() -> None:
    failed = paper_like()
    failed[0]["completed"] = False  # onoff_0to30 stopped early: its peak so far is a bound
    assert status("no_larger_current", failed, "0to30") == "inconclusive"
    assert status("no_larger_current", failed, "90to30") == "pass"
    missing = paper_like()
    missing[2]["overshoot_deg"] = None  # mpc_cam30_0to30 without the figure
    assert status("mpc_less_oscillation", missing, "0to30") == "inconclusive"


def test_missing_scenario_and_failed_run() -> None:
    """A missing scenario is inconclusive; a failed run has not settled."""
    metrics = [m for m in paper_like() if m["strategy"] != "mpc_cam5"]
    c = by_id(evaluate_claims(metrics))
    assert c["mpc_cam5_does_not_settle"]["status"] == "inconclusive"
    assert "not run" in c["mpc_cam5_does_not_settle"]["notes"][0]
    assert c["mpc_faster_than_onoff"]["status"] == "pass"
    failed = paper_like()
    failed[2]["completed"] = False  # mpc_cam30_0to30 stopped early: its time is not a result
    assert by_id(evaluate_claims(failed))["mpc_cam30_about_4s"]["status"] == "fail"


def test_unknown_claim_id() -> None:
    """Asking for a claim that does not exist names it."""
    with pytest.raises(KeyError, match="no_such_claim"):
        claim("no_such_claim")


# ------------------------------------------------------------------ the real runs
CAM5_SETTLES = (
    "camera-only 5 Hz settles (4.21 s from 0 deg, 4.55 s from 90 deg, 0.06 s before "
    "camera 30 Hz there): the governed reference, planned anew from rest when the "
    "estimate leaves it, and the 1 Hz pre-sampling low-pass leave the aliased 5 Hz "
    "residual below the band; no pitch weight and no low-pass of 1-6 Hz loses the 5 Hz "
    "camera while camera 30 Hz stays in its band (the feedback_gain sweep); the paper "
    "reports loss of regulation"
)
FUSION_TIES = (
    "the EKF with a 1 Hz camera settles within 0.03 s of camera 30 Hz (4.19 / 4.63 s "
    "against 4.19 / 4.61 s) with 0.11 deg less overshoot from 0 deg: both estimates reach "
    "the MPC through the same notch and 1 Hz low-pass, and the accelerometer's gravity "
    "reference makes the fused pitch as good as 30 Hz vision for that slow loop; the "
    "paper reports a 1-2 s fusion cost and slightly more overshoot"
)
DEVIATIONS = {
    ("mpc_cam5_does_not_settle", "0to30"): CAM5_SETTLES,
    ("mpc_cam5_does_not_settle", "90to30"): CAM5_SETTLES,
    ("mpc_cam30_fastest", "90to30"): CAM5_SETTLES,
    ("fusion_more_overshoot", "0to30"): FUSION_TIES,
    ("ordering_consistent", ""): f"{CAM5_SETTLES}; and {FUSION_TIES}",
}
"""Claims the calibrated model does not reproduce (docs/calibration.md, "Known
deviations"), by (claim id, maneuver). Strict xfails: the test fails as soon as the
model reproduces the claim, so the list and the document can be corrected."""


def claim_cases() -> list[Any]:
    """One case per claim and maneuver (one per claim across the maneuvers)."""
    cases = []
    for spec in CLAIMS:
        for maneuver in MANEUVERS if spec.per_maneuver else (None,):
            reason = DEVIATIONS.get((spec.id, maneuver or ""))
            marks = (
                [pytest.mark.xfail(strict=True, reason=f"known deviation: {reason}")]
                if reason
                else []
            )
            case_id = spec.id if maneuver is None else f"{spec.id}-{maneuver}"
            cases.append(pytest.param(spec, maneuver, id=case_id, marks=marks))
    return cases


def test_every_deviation_names_a_claim() -> None:
    """The deviation list refers to claims and maneuvers that exist ("" for a claim across both)."""
    ids = {c.id for c in CLAIMS}
    for claim_id, maneuver in DEVIATIONS:
        assert claim_id in ids and maneuver in (*MANEUVERS, ""), (claim_id, maneuver)


@pytest.mark.slow
def test_the_runs_are_the_paper_trial(paper_reproduction: Reproduction) -> None:
    """Every scenario completed the full trial, so no claim rests on a short run."""
    metrics = paper_reproduction.metrics
    assert [(m["strategy"], m["maneuver"]) for m in metrics] == [
        (s, m) for s in STRATEGIES for m in MANEUVERS
    ]
    for m in metrics:
        assert m["completed"], (m["scenario"], m["error"])
        assert m["stop_time_s"] == pytest.approx(TRIAL_S), m["scenario"]


@pytest.mark.slow
@pytest.mark.parametrize(("spec", "maneuver"), claim_cases())
def test_paper_claim(
    paper_reproduction: Reproduction, spec: ClaimSpec, maneuver: str | None
) -> None:
    """The claim holds on the 20 s runs (in ``maneuver``; across both if None)."""
    outcome = spec.evaluate(MetricsIndex(paper_reproduction.metrics))
    verdict = outcome.status if maneuver is None else outcome.by_maneuver[maneuver]
    assert verdict == "pass", (
        f"{spec.claim} ({spec.criterion}): {verdict}; simulated {outcome.figure}"
        + "".join(f"; {n}" for n in outcome.notes)
    )
