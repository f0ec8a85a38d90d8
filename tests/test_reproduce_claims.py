"""Claims of the paper: computed from metrics (hand-written lists), and asserted on a full run.

The unit tests feed :func:`capsule_cosim.harness.paper.claims.evaluate_claims` hand-written metrics lists
that hit pass, fail and inconclusive. The tests at the end run the full 20 s
reproduction once (session fixture, in-process backend, two workers) and assert the
paper's claims directly on its ``metrics.json``; they pass or fail with the
calibration of ``components/parameters.py``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from capsule_cosim.harness.paper.claims import CLAIMS, MANEUVERS, STRATEGIES, evaluate_claims

PAPER_LIKE = {
    # strategy: (settling 0to30, settling 90to30, overshoot, iae, peak current)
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
    stop: float = 20.0,
    t0: float = 1.0,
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
        "control_start_s": t0,
        "settling_band_deg": 2.5,
        "settling_dwell_s": 1.0,
        "stop_time_s": stop,
        "completed": True,
        "error": None,
    }


def paper_like(stop: float = 20.0, **changes: tuple[Any, ...]) -> list[dict[str, Any]]:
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


def test_every_claim_passes_on_paper_figures() -> None:
    """The paper's own figures pass every claim."""
    claims = evaluate_claims(paper_like())
    assert [c["id"] for c in claims] == [c.id for c in CLAIMS]
    failing = {c["id"]: c["figure"] for c in claims if c["status"] != "pass"}
    assert not failing
    for c in claims:
        assert c["passed"] is True
        assert set(c) >= {"claim", "source", "criterion", "simulated", "figure", "notes"}
    json.dumps(claims, allow_nan=False)  # JSON without infinities


def test_speedup_is_a_lower_bound_when_onoff_never_settles() -> None:
    """An unsettled baseline gives a lower bound on the ratio: the run's 19 s after
    control start less the 1 s dwell (it might enter the band for good at 18 s)."""
    c = by_id(evaluate_claims(paper_like()))["mpc_faster_than_onoff"]
    sim = c["simulated"]["0to30"]
    assert sim["ratio"] == {"value": pytest.approx(18.0 / 4.0), "bound": "lower"}
    assert sim["onoff_settling_time_s"] == {"value": 18.0, "bound": "lower"}
    assert any("lower bound" in n for n in c["notes"])
    # MPC at 7 s: the bound 18/7 = 2.6 < 3 cannot decide -> inconclusive, not fail
    c = by_id(evaluate_claims(paper_like(mpc_cam30=(7.0, 7.0, 5.0, 40.0, 0.7))))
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
        "fusion_costs_1to2s",  # fusion > 19 s vs 8 s
        "fusion_more_overshoot",
        "no_larger_current",
        "ordering_consistent",  # 5 Hz < 30 Hz in 0to30, > in 90to30
    ):
        assert c[cid]["status"] == "fail", (cid, c[cid]["figure"])
        assert c[cid]["passed"] is False


def test_short_runs_are_inconclusive_not_passing() -> None:
    """A 4 s run cannot show that something does not settle within 20 s."""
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


# ------------------------------------------------------------------ full 20 s run
def deviation(reason: str, only: str | None = None) -> list[Any]:
    """Maneuvers for a paper claim the calibrated model does not reproduce.

    A strict xfail (docs/calibration.md, "Known deviations"): the test fails loudly as
    soon as the model starts to reproduce the claim, so the doc can be corrected.
    """
    mark = pytest.mark.xfail(strict=True, reason=f"known deviation: {reason}")
    return [pytest.param(m, marks=mark) if only in (None, m) else m for m in MANEUVERS]


@pytest.fixture(scope="session")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    """The default reproduction (20 s, every scenario), in-process backend, two workers."""
    from capsule_cosim.harness.paper.reproduce import reproduce

    out = tmp_path_factory.mktemp("reproduce_full")
    reproduce(out, backend="inprocess", jobs=2, show_progress=False, log=lambda _: None)
    return out, json.loads((out / "metrics.json").read_text())


def _ts(metrics: list[dict[str, Any]], strategy: str, maneuver: str) -> float | None:
    """Settling time of a completed 20 s scenario (None: not settled)."""
    (m,) = [x for x in metrics if x["strategy"] == strategy and x["maneuver"] == maneuver]
    assert m["completed"], m["error"]
    assert m["stop_time_s"] == pytest.approx(20.0)
    return m["settling_time_s"]


def _m(metrics: list[dict[str, Any]], strategy: str, maneuver: str) -> dict[str, Any]:
    """The metrics object of one scenario."""
    (m,) = [x for x in metrics if x["strategy"] == strategy and x["maneuver"] == maneuver]
    return m


def test_full_run_claims_json_is_computed_from_metrics(
    full_run: tuple[Path, list[dict[str, Any]]],
) -> None:
    """claims.json equals the claims evaluated from metrics.json."""
    out, metrics = full_run
    assert len(metrics) == 8
    assert json.loads((out / "claims.json").read_text()) == evaluate_claims(metrics)


@pytest.mark.parametrize("maneuver", MANEUVERS)
def test_paper_mpc_cam30_settles_in_about_4s(
    full_run: tuple[Path, list[dict[str, Any]]], maneuver: str
) -> None:
    """V-C, V-D: about 4 s (0->30), less than 4 s (90->30); 1 s slack."""
    ts = _ts(full_run[1], "mpc_cam30", maneuver)
    assert ts is not None and ts <= 5.0, f"mpc_cam30_{maneuver}: settling time {ts} s"


@pytest.mark.parametrize("maneuver", MANEUVERS)
def test_paper_fusion_cam1_settles_in_about_6s_5s(
    full_run: tuple[Path, list[dict[str, Any]]], maneuver: str
) -> None:
    """V-C, V-D: about 6 s (0->30) and 5 s (90->30), stable at 1 Hz; 1 s slack."""
    ts = _ts(full_run[1], "mpc_ekf_cam1", maneuver)
    limit = {"0to30": 7.0, "90to30": 6.0}[maneuver]
    assert ts is not None and ts <= limit, f"mpc_ekf_cam1_{maneuver}: settling time {ts} s"


@pytest.mark.parametrize("maneuver", MANEUVERS)
@pytest.mark.parametrize("strategy", ["onoff", "mpc_cam5"])
def test_paper_not_settled_within_the_20s_trial(
    full_run: tuple[Path, list[dict[str, Any]]], strategy: str, maneuver: str
) -> None:
    """V-C, V-D, VI-B: on-off needs more than 20 s; camera-only MPC at 5 Hz fails to
    settle. Neither has settled by the end of the 20 s trial."""
    ts = _ts(full_run[1], strategy, maneuver)
    assert ts is None, f"{strategy}_{maneuver} settles in {ts} s"


@pytest.mark.parametrize("maneuver", MANEUVERS)
def test_paper_mpc_three_to_five_times_faster(
    full_run: tuple[Path, list[dict[str, Any]]], maneuver: str
) -> None:
    """Abstract, VI-A, VII: at least 3x (on-off unsettled: (stop - t0) / T_mpc bounds it)."""
    metrics = full_run[1]
    mpc = _ts(metrics, "mpc_cam30", maneuver)
    onoff = _ts(metrics, "onoff", maneuver)
    assert mpc is not None and mpc > 0, f"mpc_cam30_{maneuver} does not settle"
    m = _m(metrics, "onoff", maneuver)
    onoff_bound = onoff if onoff is not None else m["stop_time_s"] - m["control_start_s"]
    assert onoff_bound / mpc >= 3.0, f"on-off {onoff_bound} s (bound) / MPC {mpc} s"


@pytest.mark.parametrize("maneuver", MANEUVERS)
def test_paper_fusion_costs_one_to_two_seconds(
    full_run: tuple[Path, list[dict[str, Any]]], maneuver: str
) -> None:
    """VI-C: fusion at 1 Hz settles later than 30 Hz vision by a modest 1-2 s (+0.5 s)."""
    fused = _ts(full_run[1], "mpc_ekf_cam1", maneuver)
    full = _ts(full_run[1], "mpc_cam30", maneuver)
    assert fused is not None and full is not None, f"fusion {fused} s, 30 Hz {full} s"
    assert 0.0 <= fused - full <= 2.5, f"fusion {fused} s, 30 Hz {full} s"


@pytest.mark.parametrize("maneuver", MANEUVERS)
def test_paper_mpc_reduces_overshoot_and_iae(
    full_run: tuple[Path, list[dict[str, Any]]], maneuver: str
) -> None:
    """Abstract, VI-A: MPC less oscillatory than on-off (overshoot and IAE)."""
    mpc, onoff = _m(full_run[1], "mpc_cam30", maneuver), _m(full_run[1], "onoff", maneuver)
    for key in ("overshoot_deg", "iae_deg_s"):
        assert mpc[key] < onoff[key], f"{key}: MPC {mpc[key]:.3g}, on-off {onoff[key]:.3g}"


@pytest.mark.parametrize(
    "maneuver",
    deviation("from 0 deg fusion overshoots 2.6 deg, 30 Hz vision 6.1 deg", "0to30"),
)
def test_paper_fusion_overshoots_slightly_more(
    full_run: tuple[Path, list[dict[str, Any]]], maneuver: str
) -> None:
    """VI-C: the fused estimate gives slightly more overshoot than 30 Hz vision."""
    fused = _m(full_run[1], "mpc_ekf_cam1", maneuver)["overshoot_deg"]
    full = _m(full_run[1], "mpc_cam30", maneuver)["overshoot_deg"]
    assert fused >= full, f"fusion {fused:.2f} deg, 30 Hz {full:.2f} deg"


@pytest.mark.parametrize(
    "maneuver", deviation("the MPC peaks 10-46 mA above the on-off current while damping")
)
def test_paper_no_larger_current_than_onoff(
    full_run: tuple[Path, list[dict[str, Any]]], maneuver: str
) -> None:
    """VII: the improvement comes without increasing the actuation magnitude."""
    onoff = _m(full_run[1], "onoff", maneuver)["peak_current_a"]
    for s in ("mpc_cam30", "mpc_ekf_cam1"):
        peak = _m(full_run[1], s, maneuver)["peak_current_a"]
        assert peak <= onoff + 0.01, f"{s}_{maneuver}: {peak:.3f} A, on-off {onoff:.3f} A"
