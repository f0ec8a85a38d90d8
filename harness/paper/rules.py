"""Rules that decide a claim of the paper from the metrics of the eight scenarios.

A rule is a function ``MetricsIndex -> Outcome``; the factories of this module build
one from the strategies it compares and the threshold it applies, which
:mod:`capsule_cosim.harness.paper.claims` supplies.

A settling time is known as an interval: ``[T, T]`` when the run settles, and
``(stop - t0 - dwell, inf)`` when it has not settled by the end of the run (it might
settle later; ``dwell`` is the metrics' ``settling_dwell_s``, the final stretch inside
the band that counts as staying, so a run entering the band in its last ``dwell``
seconds might still settle there). "Settled within a trial of ``T_trial`` seconds"
likewise means settled at or before ``T_trial - t0 - dwell``. A verdict that depends on
where in the interval the true value lies is *inconclusive* (a longer run decides);
otherwise it passes or fails. A ratio against a baseline that never settles is
therefore a lower bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from capsule_cosim.components import closed_loop

MANEUVERS: tuple[str, ...] = tuple(closed_loop.MANEUVERS)
"""The two maneuvers, in the paper's order."""
STRATEGIES: tuple[str, ...] = tuple(closed_loop.STRATEGIES)
"""The four strategies, in the paper's order (cases A-D)."""

Interval = tuple[float, float]
Status = str  # "pass" | "fail" | "inconclusive"


class MissingScenarioError(KeyError):
    """A claim needs a scenario that is not in the metrics list."""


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

    def trial_limit(self, strategy: str, maneuver: str, trial_s: float) -> float:
        """Latest settle instant after control start that a ``trial_s`` trial can show, s."""
        return trial_s - self.control_start(strategy, maneuver) - self.dwell(strategy, maneuver)

    def horizon(self, strategy: str, maneuver: str) -> float:
        """Simulated time after control start, s."""
        m = self.get(strategy, maneuver)
        return float(m.get("stop_time_s") or 0.0) - float(m.get("control_start_s") or 0.0)

    def control_start(self, strategy: str, maneuver: str) -> float:
        """Control start ``t0`` of a scenario, s."""
        return float(self.get(strategy, maneuver).get("control_start_s") or 0.0)

    def value(self, strategy: str, maneuver: str, key: str) -> float:
        """A numeric metric (NaN if absent)."""
        v = self.get(strategy, maneuver).get(key)
        return math.nan if v is None else float(v)

    def covers(self, strategy: str, maneuver: str, trial_s: float) -> bool:
        """Did the run cover the whole ``trial_s`` trial (s)? A metric accumulated over
        the run (overshoot, IAE, peak current) of a shorter or unfinished run is a lower
        bound of the trial's."""
        m = self.get(strategy, maneuver)
        return bool(m.get("completed", True)) and float(m.get("stop_time_s") or 0.0) >= trial_s


@dataclass(frozen=True)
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
    by_maneuver : dict of str to str
        The verdict in each maneuver (``status`` combines them); empty for a claim
        that compares the maneuvers with each other.
    """

    status: Status
    simulated: dict[str, Any]
    figure: str
    notes: list[str] = field(default_factory=list)
    by_maneuver: dict[str, Status] = field(default_factory=dict)


Rule = Callable[[MetricsIndex], Outcome]
"""Decides one claim from the metrics."""


# ------------------------------------------------------------------ intervals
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


def json_interval(iv: Interval) -> dict[str, Any]:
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


def combine(statuses: Iterable[Status]) -> Status:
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


def _outcome(
    per: Mapping[str, Sequence[Status]], sim: dict[str, Any], figure: str, notes: list[str]
) -> Outcome:
    """An outcome from the statuses of each maneuver."""
    by_maneuver = {m: combine(st) for m, st in per.items()}
    return Outcome(combine(by_maneuver.values()), sim, figure, notes, by_maneuver)


# ------------------------------------------------------------------ rules
def speedup(baseline: str, strategy: str, minimum: float, maximum: float) -> Rule:
    """Settling-time ratio ``baseline / strategy`` at least ``minimum`` in each maneuver.

    A ratio above ``maximum`` (the paper's upper figure) is noted, not failed.
    """

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        per: dict[str, list[Status]] = {}
        parts, notes = [], []
        for m in MANEUVERS:
            a, b = ix.settling(baseline, m), ix.settling(strategy, m)
            r = _ratio(a, b)
            st = "pass" if r[0] >= minimum else "fail" if r[1] < minimum else "inconclusive"
            per[m] = [st]
            sim[m] = {
                "ratio": json_interval(r),
                f"{baseline}_settling_time_s": json_interval(a),
                f"{strategy}_settling_time_s": json_interval(b),
            }
            parts.append(f"{m}: {fmt_interval(r, 'x', 1)}")
            if a[0] != a[1] and 0.0 < r[0] < math.inf:
                notes.append(
                    f"{m}: {baseline} does not settle within the run, so the ratio is a "
                    f"lower bound: > {a[0]:.1f} s / {fmt_settling(b)}"
                )
            if st == "inconclusive":
                who = strategy if b[0] != b[1] else baseline
                notes.append(f"{m}: {_longer_hint(ix, who, m)}")
            if r[0] > maximum and r[0] != math.inf:
                notes.append(f"{m}: faster than the paper's upper figure of {maximum:g}x")
        return _outcome(per, sim, "; ".join(parts), notes)

    return evaluate


def settles_within(strategies: Sequence[str], limits: Mapping[str, float]) -> Rule:
    """Each strategy settles within ``limits[maneuver]`` s after control start."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        per: dict[str, list[Status]] = {}
        parts, notes = [], []
        for m in MANEUVERS:
            sim[m] = {}
            per[m] = []
            for s in strategies:
                iv = ix.settling(s, m)
                st = _at_most(iv, limits[m])
                per[m].append(st)
                sim[m][f"{s}_settling_time_s"] = json_interval(iv)
                parts.append(f"{s} {m}: {fmt_settling(iv)}")
                if st == "inconclusive":
                    notes.append(_longer_hint(ix, s, m))
            sim[m]["limit_s"] = limits[m]
        return _outcome(per, sim, "; ".join(parts), notes)

    return evaluate


def within_trial(strategy: str, settles: bool, trial_s: float) -> Rule:
    """``strategy`` settles within a ``trial_s`` trial in each maneuver (``settles``), or
    its settle instant lies after the trial (not settled in a ``trial_s`` run)."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        per: dict[str, list[Status]] = {}
        parts, notes = [], []
        for m in MANEUVERS:
            iv = ix.settling(strategy, m)
            limit = ix.trial_limit(strategy, m, trial_s)
            st = _at_most(iv, limit) if settles else _more_than(iv, limit)
            per[m] = [st]
            sim[m] = {"settling_time_s": json_interval(iv)}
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
                    else f"{m}: the run ends before t = {trial_s:g} s; run with "
                    f"--stop-time {trial_s:g} or more"
                )
        return _outcome(per, sim, "; ".join(parts), notes)

    return evaluate


def fastest(strategy: str) -> Rule:
    """``strategy`` settles before every other strategy in each maneuver."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        per: dict[str, list[Status]] = {}
        parts, notes = [], []
        for m in MANEUVERS:
            mine = ix.settling(strategy, m)
            sim[m] = {f"{strategy}_settling_time_s": json_interval(mine)}
            per[m] = []
            for other in STRATEGIES:
                if other == strategy:
                    continue
                theirs = ix.settling(other, m)
                sim[m][f"{other}_settling_time_s"] = json_interval(theirs)
                if mine[1] < theirs[0] or (mine[1] <= theirs[0] and math.isinf(theirs[1])):
                    st = "pass"
                elif mine[0] >= theirs[1]:
                    st = "fail"
                    notes.append(f"{m}: {other} settles in {fmt_settling(theirs)}")
                else:
                    st = "inconclusive"
                    notes.append(f"{m}: {strategy} and {other} both unsettled within the run")
                per[m].append(st)
            parts.append(f"{m}: {fmt_settling(mine)} ({combine(per[m])})")
        return _outcome(per, sim, "; ".join(parts), notes)

    return evaluate


def settling_cost(strategy: str, reference: str, maximum: float) -> Rule:
    """``strategy`` settles 0 to ``maximum`` s later than ``reference`` in each maneuver."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        sim: dict[str, Any] = {}
        per: dict[str, list[Status]] = {}
        parts, notes = [], []
        for m in MANEUVERS:
            e, c = ix.settling(strategy, m), ix.settling(reference, m)
            d = (e[0] - c[1], e[1] - c[0])
            if d[0] >= 0.0 and d[1] <= maximum:
                st = "pass"
            elif d[1] < 0.0 or d[0] > maximum:
                st = "fail"
            else:
                st = "inconclusive"
                for s, iv in ((strategy, e), (reference, c)):
                    if iv[0] != iv[1]:
                        notes.append(_longer_hint(ix, s, m))
            per[m] = [st]
            sim[m] = {
                "cost_s": json_interval(d),
                f"{strategy}_settling_time_s": json_interval(e),
                f"{reference}_settling_time_s": json_interval(c),
            }
            parts.append(f"{m}: {fmt_interval(d)}")
        return _outcome(per, sim, "; ".join(parts), notes)

    return evaluate


def _compare(
    ix: MetricsIndex,
    key: str,
    better: str,
    worse: str,
    tol: float,
    allow_equal: bool,
    trial_s: float,
) -> tuple[dict[str, Status], dict[str, Any], list[str]]:
    """Per maneuver: is metric ``key`` of ``better`` below that of ``worse`` (+ ``tol``)
    over the ``trial_s`` trial (s)?

    The metric is one accumulated over the run: where either run ended before the trial
    did (or failed), or a value is missing, the verdict is inconclusive.
    """
    statuses: dict[str, Status] = {}
    sim: dict[str, Any] = {}
    parts = []
    for m in MANEUVERS:
        a, b = ix.value(better, m, key), ix.value(worse, m, key)
        short = [s for s in (better, worse) if not ix.covers(s, m, trial_s)]
        ok = a <= b + tol if allow_equal else a < b
        if short or math.isnan(a) or math.isnan(b):
            statuses[m] = "inconclusive"
        else:
            statuses[m] = "pass" if ok else "fail"
        sim[m] = {f"{better}_{key}": _num(a), f"{worse}_{key}": _num(b)}
        why = f" (over runs shorter than the {trial_s:g} s trial: lower bounds)" if short else ""
        parts.append(f"{m}: {a:.3g} vs {b:.3g}{why}")
    return statuses, sim, parts


def below(better: str, worse: str, metrics: Sequence[tuple[str, str]], trial_s: float) -> Rule:
    """Every metric of ``better`` strictly below that of ``worse`` in each maneuver, over
    the ``trial_s`` trial (s).

    ``metrics`` holds (key, label) pairs: the metrics key and its label in the figure.
    """

    def evaluate(ix: MetricsIndex) -> Outcome:
        per: dict[str, list[Status]] = {m: [] for m in MANEUVERS}
        sim: dict[str, Any] = {m: {} for m in MANEUVERS}
        texts = []
        for key, label in metrics:
            st, sm, parts = _compare(ix, key, better, worse, 0.0, False, trial_s)
            for m in MANEUVERS:
                per[m].append(st[m])
                sim[m].update(sm[m])
            texts.append(f"{label} " + ", ".join(parts))
        return _outcome(per, sim, "; ".join(texts), [])

    return evaluate


def at_least(larger: str, smaller: str, key: str, label: str, trial_s: float) -> Rule:
    """Metric ``key`` of ``larger`` at least that of ``smaller`` in each maneuver, over the
    ``trial_s`` trial (s)."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        st, sim, parts = _compare(ix, key, smaller, larger, 0.0, True, trial_s)
        return _outcome({m: [s] for m, s in st.items()}, sim, f"{label}: " + ", ".join(parts), [])

    return evaluate


def no_larger(
    strategies: Sequence[str], baseline: str, key: str, tol: float, label: str, trial_s: float
) -> Rule:
    """Metric ``key`` of each strategy at most that of ``baseline`` + ``tol`` in each
    maneuver, over the ``trial_s`` trial (s)."""

    def evaluate(ix: MetricsIndex) -> Outcome:
        per: dict[str, list[Status]] = {m: [] for m in MANEUVERS}
        sim: dict[str, Any] = {}
        texts = []
        for s in strategies:
            st, sm, parts = _compare(ix, key, s, baseline, tol, True, trial_s)
            for m in MANEUVERS:
                per[m].append(st[m])
                sim.setdefault(m, {}).update(sm[m])
            texts.append(f"{s} vs {baseline}: " + ", ".join(parts))
        return _outcome(per, sim, f"{label} " + "; ".join(texts), [])

    return evaluate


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


def consistent_ordering(ix: MetricsIndex) -> Outcome:
    """Every pair of strategies ordered by settling time in both maneuvers is ordered the
    same way (a claim across the maneuvers: no verdict per maneuver)."""
    first, second = MANEUVERS
    rel = {m: _order(ix, m) for m in MANEUVERS}
    statuses, notes = [], []
    for pair in rel[first]:
        r1, r2 = rel[first][pair], rel[second][pair]
        if r1 == "?" and r2 == "?":
            continue
        if "?" in (r1, r2):
            statuses.append("inconclusive")
            notes.append(f"{pair[0]} vs {pair[1]}: ordered in one maneuver only")
        elif r1 != r2:
            statuses.append("fail")
            notes.append(f"{pair[0]} vs {pair[1]}: {r1} in {first}, {r2} in {second}")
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
    return Outcome(combine(statuses), sim, "; ".join(parts), notes)
