"""The paper's testable claims, evaluated from the ``metrics.json`` of a reproduction.

Every claim of the abstract, the results (V-C, V-D), the discussion (VI) and the
conclusion (VII) that the simulation can test is one :class:`ClaimSpec`; its verdict is
computed from the metrics list only (one object per scenario with ``strategy``,
``maneuver`` and the metrics of ``capsule-cosim run``), never written by hand.

A settling time is known as an interval: ``[T, T]`` when the run settles, and
``(stop - t0 - dwell, inf)`` when it has not settled by the end of the run (it might
settle later; ``dwell`` is the metrics' ``settling_dwell_s``, the final stretch inside
the band that counts as staying, so a run entering the band in its last ``dwell``
seconds might still settle there). "Settled within the trial" likewise means settled
at or before ``TRIAL_S - t0 - dwell``, with the evidence of staying inside the trial.
A claim whose verdict depends on where in the interval the true value lies is
*inconclusive* (run longer with ``--stop-time``); otherwise it passes or fails. A
ratio against a baseline that never settles is therefore a lower bound.

Tolerances on the paper's approximate figures are constants of this module, stated in
each claim's ``criterion``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

MANEUVERS = ("0to30", "90to30")
"""The two maneuvers, in the paper's order."""
STRATEGIES = ("onoff", "mpc_cam30", "mpc_cam5", "mpc_ekf_cam1")
"""The four strategies, in the paper's order (cases A-D)."""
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

Interval = tuple[float, float]
Status = str  # "pass" | "fail" | "inconclusive"


class MetricsIndex:
    """The metrics list keyed by (strategy, maneuver).

    Parameters
    ----------
    metrics : iterable of mapping
        One object per scenario with ``strategy``, ``maneuver``, ``settling_time_s``,
        ``control_start_s``, ``stop_time_s``, ``overshoot_deg``, ``iae_deg_s``,
        ``peak_current_a``.
    """

    def __init__(self, metrics: Iterable[Mapping[str, Any]]) -> None:
        self.rows: dict[tuple[str, str], Mapping[str, Any]] = {}
        for m in metrics:
            self.rows[(str(m["strategy"]), str(m["maneuver"]))] = m

    def get(self, strategy: str, maneuver: str) -> Mapping[str, Any]:
        """The metrics of one scenario; :class:`MissingScenarioError` if it was not run."""
        try:
            return self.rows[(strategy, maneuver)]
        except KeyError:
            raise MissingScenarioError(f"{strategy}_{maneuver}") from None

    def settling(self, strategy: str, maneuver: str) -> Interval:
        """Settling time after control start as an interval, s (see module docstring)."""
        m = self.get(strategy, maneuver)
        ts = m.get("settling_time_s")
        if ts is not None and m.get("completed", True):
            return (float(ts), float(ts))
        horizon = self.horizon(strategy, maneuver)
        return (max(horizon - self.dwell(strategy, maneuver), 0.0), math.inf)

    def dwell(self, strategy: str, maneuver: str) -> float:
        """Final stretch inside the band that counts as settled, s (0 if not recorded)."""
        return float(self.get(strategy, maneuver).get("settling_dwell_s") or 0.0)

    def trial_limit(self, strategy: str, maneuver: str) -> float:
        """Latest settle instant after control start that the trial can show, s."""
        return TRIAL_S - self.control_start(strategy, maneuver) - self.dwell(strategy, maneuver)

    def horizon(self, strategy: str, maneuver: str) -> float:
        """Simulated time after control start, s."""
        m = self.get(strategy, maneuver)
        return float(m.get("stop_time_s") or 0.0) - float(m.get("control_start_s") or 0.0)

    def control_start(self, strategy: str, maneuver: str) -> float:
        """Control start of a scenario, s."""
        return float(self.get(strategy, maneuver).get("control_start_s") or 0.0)

    def value(self, strategy: str, maneuver: str, key: str) -> float:
        """A numeric metric (NaN if absent)."""
        v = self.get(strategy, maneuver).get(key)
        return math.nan if v is None else float(v)


class MissingScenarioError(KeyError):
    """A claim needs a scenario that is not in the metrics list."""


@dataclass
class Outcome:
    """The verdict of a claim on one set of metrics.

    Attributes
    ----------
    status : {'pass', 'fail', 'inconclusive'}
        The verdict.
    simulated : dict
        The simulated figures the verdict rests on (JSON-serialisable), per maneuver.
    figure : str
        One line stating the simulated figure.
    notes : list of str
        How a bound arose, what to run to decide an inconclusive verdict.
    """

    status: Status
    simulated: dict[str, Any]
    figure: str
    notes: list[str] = field(default_factory=list)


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
    """

    id: str
    claim: str
    source: str
    criterion: str
    evaluate: Callable[[MetricsIndex], Outcome]


# ------------------------------------------------------------------ helpers
def fmt_interval(iv: Interval, unit: str = "s", digits: int = 2) -> str:
    """``'4.00 s'`` (known), ``'> 19.00 s'`` (lower bound), ``'< 2.00 s'``, ``'1.00-2.00 s'``."""
    lo, hi = iv
    if lo == hi:
        return f"{lo:.{digits}f} {unit}"
    if math.isinf(lo) and math.isinf(hi):
        return "unknown"
    if math.isinf(hi):
        return f"> {lo:.{digits}f} {unit}"
    if math.isinf(lo):
        return f"< {hi:.{digits}f} {unit}"
    return f"{lo:.{digits}f}-{hi:.{digits}f} {unit}"


def fmt_settling(iv: Interval) -> str:
    """A settling interval with 'not settled' spelled out."""
    return fmt_interval(iv) if iv[0] == iv[1] else f"not settled ({fmt_interval(iv)})"


def _json_interval(iv: Interval) -> dict[str, Any]:
    """An interval as JSON (no infinities): value and bound, or low and high."""
    lo, hi = iv
    if lo == hi:
        return {"value": lo, "bound": "exact"}
    if math.isinf(lo) and math.isinf(hi):
        return {"value": None, "bound": "unknown"}
    if math.isinf(hi):
        return {"value": lo, "bound": "lower"}
    if math.isinf(lo):
        return {"value": hi, "bound": "upper"}
    return {"low": lo, "high": hi, "bound": "interval"}


def _num(v: float) -> float | None:
    """A float for JSON: NaN (metric absent) becomes None."""
    return None if math.isnan(v) else v


def _combine(statuses: Iterable[Status]) -> Status:
    """Fail if any fails, else inconclusive if any is, else pass."""
    s = list(statuses)
    if "fail" in s:
        return "fail"
    if "inconclusive" in s:
        return "inconclusive"
    return "pass"


def _at_most(iv: Interval, limit: float) -> Status:
    """Is the value <= limit?"""
    if iv[1] <= limit:
        return "pass"
    if iv[0] > limit or (iv[0] >= limit and math.isinf(iv[1])):
        return "fail"
    return "inconclusive"


def _more_than(iv: Interval, limit: float) -> Status:
    """Is the value > limit? (a lower bound at the limit counts: the value exceeds it)."""
    if iv[0] > limit or (iv[0] >= limit and math.isinf(iv[1])):
        return "pass"
    if iv[1] <= limit:
        return "fail"
    return "inconclusive"


def _ratio(num: Interval, den: Interval) -> Interval:
    """Interval of num / den for positive times; lower end -inf when only bounded above."""
    lo = num[0] / den[1] if den[1] > 0 else math.inf
    hi = num[1] / den[0] if den[0] > 0 else math.inf
    if lo <= 0.0:  # only an upper bound (or nothing) is known
        return (-math.inf, hi)
    return (lo, hi)


def _longer_hint(ix: MetricsIndex, strategy: str, maneuver: str) -> str:
    """Note: the scenario has not settled; a longer run can decide."""
    return (
        f"{strategy}_{maneuver} has not settled within the run "
        f"({ix.horizon(strategy, maneuver):.1f} s after control start); "
        "a longer --stop-time can decide"
    )


# ------------------------------------------------------------------ claims
def _speedup(baseline_of: str, strategy: str) -> Callable[[MetricsIndex], Outcome]:
    """Claim: settling-time ratio ``baseline_of / strategy`` >= SPEEDUP_MIN per maneuver."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        statuses, parts, notes = [], [], []
        for m in MANEUVERS:
            a, b = ix.settling(baseline_of, m), ix.settling(strategy, m)
            r = _ratio(a, b)
            st = "pass" if r[0] >= SPEEDUP_MIN else "fail" if r[1] < SPEEDUP_MIN else "inconclusive"
            statuses.append(st)
            sim[m] = {
                "ratio": _json_interval(r),
                f"{baseline_of}_settling_time_s": _json_interval(a),
                f"{strategy}_settling_time_s": _json_interval(b),
            }
            parts.append(f"{m}: {fmt_interval(r, 'x', 1)}")
            if a[0] != a[1] and 0.0 < r[0] < math.inf:
                notes.append(
                    f"{m}: {baseline_of} does not settle within the run, so the ratio is a "
                    f"lower bound: > {a[0]:.1f} s / {fmt_settling(b)}"
                )
            if st == "inconclusive":
                who = strategy if b[0] != b[1] else baseline_of
                notes.append(f"{m}: {_longer_hint(ix, who, m)}")
            if r[0] > SPEEDUP_MAX and r[0] != math.inf:
                notes.append(f"{m}: faster than the paper's upper figure of {SPEEDUP_MAX:g}x")
        return Outcome(_combine(statuses), sim, "; ".join(parts), notes)

    return evaluate


def _settles_within(
    strategies: Sequence[str], limits: Mapping[str, float]
) -> Callable[[MetricsIndex], Outcome]:
    """Claim: each strategy settles within ``limits[maneuver]`` s."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        statuses, parts, notes = [], [], []
        for m in MANEUVERS:
            sim[m] = {}
            for s in strategies:
                iv = ix.settling(s, m)
                st = _at_most(iv, limits[m])
                statuses.append(st)
                sim[m][f"{s}_settling_time_s"] = _json_interval(iv)
                parts.append(f"{s} {m}: {fmt_settling(iv)}")
                if st == "inconclusive":
                    notes.append(_longer_hint(ix, s, m))
            sim[m]["limit_s"] = limits[m]
        return Outcome(_combine(statuses), sim, "; ".join(parts), notes)

    return evaluate


def _within_trial(strategy: str, settles: bool) -> Callable[[MetricsIndex], Outcome]:
    """Claim: ``strategy`` settles within the trial in both maneuvers (``settles``), or
    its settle instant lies after the trial horizon (not settled in a 20 s run)."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        statuses, parts, notes = [], [], []
        for m in MANEUVERS:
            iv = ix.settling(strategy, m)
            limit = ix.trial_limit(strategy, m)
            st = _at_most(iv, limit) if settles else _more_than(iv, limit)
            statuses.append(st)
            sim[m] = {"settling_time_s": _json_interval(iv)}
            if settles:
                final = ix.value(strategy, m, "final_theta_deg")
                sim[m]["final_theta_deg"] = _num(final)
                parts.append(f"{m}: {fmt_settling(iv)}, final pitch {final:.1f} deg")
            else:
                sim[m]["limit_s"] = limit
                parts.append(f"{m}: {fmt_settling(iv)}")
            if st == "inconclusive":
                notes.append(
                    _longer_hint(ix, strategy, m)
                    if settles
                    else f"{m}: the run ends before t = {TRIAL_S:g} s; run with "
                    f"--stop-time {TRIAL_S:g} or more"
                )
        return Outcome(_combine(statuses), sim, "; ".join(parts), notes)

    return evaluate


def _fastest(strategy: str) -> Callable[[MetricsIndex], Outcome]:
    """Claim: ``strategy`` settles before every other strategy in both maneuvers."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        statuses, parts, notes = [], [], []
        for m in MANEUVERS:
            mine = ix.settling(strategy, m)
            sim[m] = {f"{strategy}_settling_time_s": _json_interval(mine)}
            worst: Status = "pass"
            for other in STRATEGIES:
                if other == strategy:
                    continue
                theirs = ix.settling(other, m)
                sim[m][f"{other}_settling_time_s"] = _json_interval(theirs)
                if mine[1] < theirs[0] or (mine[1] <= theirs[0] and math.isinf(theirs[1])):
                    st = "pass"
                elif mine[0] >= theirs[1]:
                    st = "fail"
                    notes.append(f"{m}: {other} settles in {fmt_settling(theirs)}")
                else:
                    st = "inconclusive"
                    notes.append(f"{m}: {strategy} and {other} both unsettled within the run")
                worst = _combine([worst, st])
            statuses.append(worst)
            parts.append(f"{m}: {fmt_settling(mine)} ({worst})")
        return Outcome(_combine(statuses), sim, "; ".join(parts), notes)

    return evaluate


def _fusion_cost(ix: MetricsIndex) -> Outcome:
    """Claim: fusion settles 0 to FUSION_COST_MAX_S s later than 30 Hz vision."""
    sim: dict[str, Any] = {}
    statuses, parts, notes = [], [], []
    for m in MANEUVERS:
        e, c = ix.settling("mpc_ekf_cam1", m), ix.settling("mpc_cam30", m)
        d = (e[0] - c[1], e[1] - c[0])
        if d[0] >= 0.0 and d[1] <= FUSION_COST_MAX_S:
            st = "pass"
        elif d[1] < 0.0 or d[0] > FUSION_COST_MAX_S:
            st = "fail"
        else:
            st = "inconclusive"
            for s, iv in (("mpc_ekf_cam1", e), ("mpc_cam30", c)):
                if iv[0] != iv[1]:
                    notes.append(_longer_hint(ix, s, m))
        statuses.append(st)
        sim[m] = {
            "cost_s": _json_interval(d),
            "mpc_ekf_cam1_settling_time_s": _json_interval(e),
            "mpc_cam30_settling_time_s": _json_interval(c),
        }
        parts.append(f"{m}: {fmt_interval(d)}")
    return Outcome(_combine(statuses), sim, "; ".join(parts), notes)


def _compare(
    key: str, better: str, worse: str, tol: float = 0.0, allow_equal: bool = False
) -> Callable[[MetricsIndex], tuple[list[Status], dict[str, Any], list[str]]]:
    """Per maneuver: is metric ``key`` of ``better`` below that of ``worse`` (+ tol)?"""

    def evaluate(ix: MetricsIndex) -> tuple[list[Status], dict[str, Any], list[str]]:
        statuses, parts = [], []
        sim: dict[str, Any] = {}
        for m in MANEUVERS:
            a, b = ix.value(better, m, key), ix.value(worse, m, key)
            ok = a <= b + tol if allow_equal else a < b
            statuses.append("pass" if ok else "fail")
            sim[m] = {f"{better}_{key}": _num(a), f"{worse}_{key}": _num(b)}
            parts.append(f"{m}: {a:.3g} vs {b:.3g}")
        return statuses, sim, parts

    return evaluate


def _less_oscillation(ix: MetricsIndex) -> Outcome:
    """Claim: MPC at 30 Hz has less overshoot and IAE than on-off."""
    st1, sim1, p1 = _compare("overshoot_deg", "mpc_cam30", "onoff")(ix)
    st2, sim2, p2 = _compare("iae_deg_s", "mpc_cam30", "onoff")(ix)
    sim = {m: {**sim1[m], **sim2[m]} for m in MANEUVERS}
    fig = "overshoot (deg) " + ", ".join(p1) + "; IAE (deg s) " + ", ".join(p2)
    return Outcome(_combine(st1 + st2), sim, fig)


def _more_overshoot_with_fusion(ix: MetricsIndex) -> Outcome:
    """Claim: fusion overshoots at least as much as 30 Hz vision."""
    st, sim, parts = _compare("overshoot_deg", "mpc_cam30", "mpc_ekf_cam1", allow_equal=True)(ix)
    return Outcome(_combine(st), sim, "overshoot (deg), 30 Hz vs fusion: " + ", ".join(parts))


def _no_larger_current(ix: MetricsIndex) -> Outcome:
    """Claim: the MPC strategies use no larger peak current than on-off."""
    statuses: list[Status] = []
    sim: dict[str, Any] = {}
    parts: list[str] = []
    for s in ("mpc_cam30", "mpc_ekf_cam1"):
        st, sm, p = _compare("peak_current_a", s, "onoff", tol=CURRENT_TOL_A, allow_equal=True)(ix)
        statuses += st
        for m in MANEUVERS:
            sim.setdefault(m, {}).update(sm[m])
        parts.append(f"{s} vs onoff: " + ", ".join(p))
    return Outcome(_combine(statuses), sim, "peak current (A) " + "; ".join(parts))


def _order(ix: MetricsIndex, m: str) -> dict[tuple[str, str], str]:
    """Pairwise relation of settling times: '<', '>' or '?' (undetermined)."""
    out = {}
    for i, a in enumerate(STRATEGIES):
        for b in STRATEGIES[i + 1 :]:
            x, y = ix.settling(a, m), ix.settling(b, m)
            if x[1] < y[0] or (x[1] <= y[0] and math.isinf(y[1]) and not math.isinf(x[1])):
                out[(a, b)] = "<"
            elif y[1] < x[0] or (y[1] <= x[0] and math.isinf(x[1]) and not math.isinf(y[1])):
                out[(a, b)] = ">"
            else:
                out[(a, b)] = "?"
    return out


def _ranking(ix: MetricsIndex, m: str) -> tuple[list[str], list[str]]:
    """(settled strategies, fastest first; strategies not settled within the run)."""
    settled = [s for s in STRATEGIES if ix.settling(s, m)[0] == ix.settling(s, m)[1]]
    settled.sort(key=lambda s: ix.settling(s, m)[0])
    return settled, [s for s in STRATEGIES if s not in settled]


def _consistent_ordering(ix: MetricsIndex) -> Outcome:
    """Claim: pairs ordered by settling time agree between maneuvers."""
    rel = {m: _order(ix, m) for m in MANEUVERS}
    statuses, notes = [], []
    for pair in rel[MANEUVERS[0]]:
        r1, r2 = rel[MANEUVERS[0]][pair], rel[MANEUVERS[1]][pair]
        if r1 == "?" and r2 == "?":
            continue
        if "?" in (r1, r2):
            statuses.append("inconclusive")
            notes.append(f"{pair[0]} vs {pair[1]}: ordered in one maneuver only")
        elif r1 != r2:
            statuses.append("fail")
            notes.append(f"{pair[0]} vs {pair[1]}: {r1} in {MANEUVERS[0]}, {r2} in {MANEUVERS[1]}")
        else:
            statuses.append("pass")
    if not statuses:
        statuses.append("inconclusive")
        notes.append("no pair of strategies is ordered in either maneuver")
    sim: dict[str, Any] = {}
    parts = []
    for m in MANEUVERS:
        settled, unsettled = _ranking(ix, m)
        sim[m] = {"settled_fastest_first": settled, "not_settled": unsettled}
        text = " < ".join(f"{s} ({ix.settling(s, m)[0]:.2f} s)" for s in settled) or "none settled"
        if unsettled:
            text += "; not settled: " + ", ".join(unsettled)
        parts.append(f"{m}: {text}")
    fig = "; ".join(parts)
    return Outcome(_combine(statuses), sim, fig, notes)


CLAIMS: tuple[ClaimSpec, ...] = (
    ClaimSpec(
        "mpc_faster_than_onoff",
        "MPC achieves about three to five times faster settling than on-off control",
        "abstract; VI-A; VII",
        f"settling-time ratio on-off / MPC (camera 30 Hz) >= {SPEEDUP_MIN:g} in both maneuvers "
        "(a lower bound when on-off does not settle within the run; the paper's own ratio "
        "is the bound > 20 s / 4-6 s)",
        _speedup("onoff", "mpc_cam30"),
    ),
    ClaimSpec(
        "fusion_outperforms_onoff",
        "MPC with camera-IMU fusion (1 Hz camera) still outperforms on-off by a wide margin",
        "VI-C; VI-A ('MPC-based controllers ... three to five times')",
        f"settling-time ratio on-off / MPC + EKF (camera 1 Hz) >= {SPEEDUP_MIN:g} in both "
        "maneuvers (lower bound as above)",
        _speedup("onoff", "mpc_ekf_cam1"),
    ),
    ClaimSpec(
        "mpc_less_oscillation",
        "MPC reduces oscillatory motion; on-off exhibits the largest overshoot",
        "abstract; V-C; VI-A; VII",
        "overshoot and IAE of MPC (camera 30 Hz) below those of on-off in both maneuvers",
        _less_oscillation,
    ),
    ClaimSpec(
        "onoff_over_20s",
        "on-off control requires more than 20 s to settle",
        "V-C; V-D; VI-A; VII",
        f"on-off not settled by t = {TRIAL_S:g} s (settle instant t0 + T > {TRIAL_S:g} s) "
        "in both maneuvers",
        _within_trial("onoff", settles=False),
    ),
    ClaimSpec(
        "mpc_cam30_about_4s",
        "MPC with 30 Hz camera feedback settles in about 4 s (0->30) and less than 4 s (90->30)",
        "V-C; V-D",
        f"MPC (camera 30 Hz) settling time <= 4 s + {APPROX_TOL_S:g} s in both maneuvers",
        _settles_within(("mpc_cam30",), {m: 4.0 + APPROX_TOL_S for m in MANEUVERS}),
    ),
    ClaimSpec(
        "mpc_settles_4to6s",
        "MPC-based controllers reach the +-2.5 deg band within approximately 4-6 s",
        "VI-A; VII",
        f"settling time of MPC (camera 30 Hz) and MPC + EKF (camera 1 Hz) <= 6 s + "
        f"{APPROX_TOL_S:g} s in both maneuvers",
        _settles_within(("mpc_cam30", "mpc_ekf_cam1"), {m: 6.0 + APPROX_TOL_S for m in MANEUVERS}),
    ),
    ClaimSpec(
        "fusion_about_6s_5s",
        "MPC with fusion and 1 Hz camera settles at about 6 s (0->30) and 5 s (90->30)",
        "V-C; V-D",
        f"MPC + EKF (camera 1 Hz) settling time <= 6 s + {APPROX_TOL_S:g} s (0to30) and "
        f"<= 5 s + {APPROX_TOL_S:g} s (90to30)",
        _settles_within(
            ("mpc_ekf_cam1",), {"0to30": 6.0 + APPROX_TOL_S, "90to30": 5.0 + APPROX_TOL_S}
        ),
    ),
    ClaimSpec(
        "mpc_cam30_fastest",
        "MPC with camera-only feedback at 30 Hz achieves the fastest convergence",
        "V-C; V-D",
        "settling time of MPC (camera 30 Hz) below every other strategy's in both maneuvers",
        _fastest("mpc_cam30"),
    ),
    ClaimSpec(
        "mpc_cam5_does_not_settle",
        "camera-only feedback at 5 Hz does not settle (fails to stabilize the system)",
        "V-C; V-D; VI-B",
        f"MPC (camera 5 Hz) not settled by t = {TRIAL_S:g} s in both maneuvers",
        _within_trial("mpc_cam5", settles=False),
    ),
    ClaimSpec(
        "fusion_cam1_stable",
        "fusing the IMU with a camera reduced to 1 Hz enables stable closed-loop pitch control",
        "abstract; V-C; V-D; VI-C; VII",
        f"MPC + EKF (camera 1 Hz) settles within the {TRIAL_S:g} s trial in both maneuvers",
        _within_trial("mpc_ekf_cam1", settles=True),
    ),
    ClaimSpec(
        "fusion_costs_1to2s",
        "fusion with a 1 Hz camera costs only a modest 1-2 s of settling relative to 30 Hz",
        "VI-C (V-C: 6 vs 4 s; V-D: 5 vs < 4 s)",
        f"settling time of MPC + EKF minus that of MPC (camera 30 Hz) in [0, "
        f"{FUSION_COST_MAX_S:g}] s in both maneuvers",
        _fusion_cost,
    ),
    ClaimSpec(
        "fusion_more_overshoot",
        "the fused-estimate response shows slightly increased overshoot compared to 30 Hz vision",
        "VI-C",
        "overshoot of MPC + EKF (camera 1 Hz) >= that of MPC (camera 30 Hz) in both maneuvers",
        _more_overshoot_with_fusion,
    ),
    ClaimSpec(
        "no_larger_current",
        "the improvements are achieved without increasing actuation magnitude",
        "VII; VI-A",
        f"peak coil current of MPC (camera 30 Hz) and MPC + EKF <= that of on-off + "
        f"{CURRENT_TOL_A:g} A in both maneuvers",
        _no_larger_current,
    ),
    ClaimSpec(
        "ordering_consistent",
        "the relative ordering of convergence speed across strategies is the same for both maneuvers",
        "V-D",
        "every pair of strategies ordered by settling time in both maneuvers is ordered the "
        "same way (pairs unsettled in both are not ordered)",
        _consistent_ordering,
    ),
)
"""Every testable claim, in the order of the paper."""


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
