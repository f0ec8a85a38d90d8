"""Verdicts of the robustness sweeps, from their CSV tables (the acceptance figures).

Bands: camera 30 Hz settles in 2-6 s; the EKF with a 1 Hz camera settles 0-3 s after
camera 30 Hz; on-off and camera-only 5 Hz are not settled within the trial. Each
function returns ``(passed, text)`` with the figures behind the verdict.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.robustness.sweeps import STOP_TIME_S, SWEEPS, columns
from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG

CAM30_BAND_S = (2.0, 6.0)
FUSION_COST_BAND_S = (0.0, 3.0)
ENGINE_TOLERANCE_S = 1.0
SUBSTEP_TOLERANCE_S = 0.3
SEED_PAIRS_REQUIRED = 18

RESIDUAL_P2P_DEG = 1.0
"""Residual the 5 Hz camera's growth starts from, deg peak to peak: the design's, at
every camera rate 0.6-1.5 deg (``camera_rate.csv``)."""
TRIAL_AFTER_CONTROL_S = STOP_TIME_S - MpcParams.control_start_s
"""The trial's time after control starts, s (19 s)."""
FEEDBACK_PERIOD_S = 1.0 / MpcParams.rate_hz
"""The MPC period of the ``feedback_gain`` designs (0.1 s), over which ``rho_per_sample``
is taken, s."""
LEAVE_BAND_RADIUS = (2.0 * SETTLING_BAND_DEG / RESIDUAL_P2P_DEG) ** (
    FEEDBACK_PERIOD_S / TRIAL_AFTER_CONTROL_S
)
"""Lifted radius per MPC period that grows the residual to the band's width within the
trial (1.0085): below it an unstable 5 Hz loop still settles."""


def table_problem(path: Path, name: str) -> str | None:
    """What keeps ``path`` from being sweep ``name``'s table as this version writes it.

    Parameters
    ----------
    path : Path
        The table.
    name : str
        A key of :data:`capsule_cosim.harness.robustness.sweeps.SWEEPS`.

    Returns
    -------
    str or None
        One line naming the file and what is wrong (a header other than the sweep's
        columns, as a table of another version of the sweep has, or no rows); None if
        it is the sweep's table.
    """
    expected = columns(name)
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, [])
            has_rows = next(reader, None) is not None
    except (UnicodeDecodeError, csv.Error) as exc:
        header, has_rows, what = [], False, f"not a CSV table: {exc}"
    else:
        what = "no rows" if header == expected else f"columns {','.join(header) or 'none'}"
    if header == expected and has_rows:
        return None
    return (
        f"{path}: not a table of the {name} sweep ({what}; its columns are "
        f"{','.join(expected)}): run the sweep again with --only {name}, or move the file"
    )


def check_tables(out: Path, skip: tuple[str, ...] = ()) -> None:
    """Refuse a sweep's table in the folder ``out``, but ``skip``'s, that is not the
    sweep's (:func:`table_problem`).

    Raises
    ------
    UserError
        The first table that is not its sweep's.
    """
    for name in SWEEPS:
        path = out / f"{name}.csv"
        if name not in skip and path.is_file() and (problem := table_problem(path, name)):
            raise UserError(problem)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _ts(row: dict[str, str]) -> float | None:
    v = row["settling_time_s"]
    return None if v == "" else float(v)


def _fmt(v: float | None) -> str:
    return "not settled" if v is None else f"{v:.2f} s"


def _bands(times: dict[tuple[str, str], float | None]) -> list[str]:
    """Band failures of one set of cases keyed (strategy, maneuver)."""
    bad = []
    for (strategy, maneuver), ts in times.items():
        if strategy == "mpc_cam30" and (ts is None or not CAM30_BAND_S[0] <= ts <= CAM30_BAND_S[1]):
            bad.append(f"{strategy} {maneuver} {_fmt(ts)}")
        if strategy == "mpc_ekf_cam1":
            ref = times.get(("mpc_cam30", maneuver))
            cost = None if ts is None or ref is None else ts - ref
            lo, hi = FUSION_COST_BAND_S
            if cost is None or not lo <= cost <= hi:
                bad.append(f"{strategy} {maneuver} {_fmt(ts)} (camera 30 Hz {_fmt(ref)})")
        if strategy in ("onoff", "mpc_cam5") and ts is not None:
            bad.append(f"{strategy} {maneuver} settles in {ts:.2f} s")
    return bad


def exchange(path: Path) -> tuple[bool, str]:
    by: dict[tuple[str, str], dict[str, float | None]] = defaultdict(dict)
    for r in _rows(path):
        by[(r["strategy"], r["maneuver"])][r["exchange"]] = _ts(r)
    worst, bad = 0.0, []
    for key, v in by.items():
        gs, ja = v["gauss-seidel"], v["jacobi"]
        if (gs is None) != (ja is None):
            bad.append(f"{key[0]} {key[1]}: {_fmt(gs)} vs {_fmt(ja)}")
        elif gs is not None and ja is not None:
            worst = max(worst, abs(gs - ja))
    ok = not bad and worst <= ENGINE_TOLERANCE_S
    return (
        ok,
        f"largest Gauss-Seidel/Jacobi difference {worst:.2f} s; verdicts differ: {bad or 'none'}",
    )


def substep(path: Path) -> tuple[bool, str]:
    by: dict[tuple[str, str], list[float | None]] = defaultdict(list)
    for r in _rows(path):
        by[(r["strategy"], r["maneuver"])].append(_ts(r))
    spread: dict[tuple[str, str], float | None] = {}
    for k, v in by.items():
        known = [x for x in v if x is not None]
        spread[k] = max(known) - min(known) if len(known) == len(v) else None
    ok = all(s is not None and s <= SUBSTEP_TOLERANCE_S for s in spread.values())
    text = "; ".join(
        f"{k[0]} {k[1]} spread {'(unsettled)' if s is None else f'{s:.2f} s'}"
        for k, s in spread.items()
    )
    return ok, text


def _band_sweep(path: Path, *keys: str) -> tuple[bool, str]:
    """The bands of each group of cases with the same values of ``keys``."""
    groups: dict[str, dict[tuple[str, str], float | None]] = defaultdict(dict)
    for r in _rows(path):
        groups[", ".join(r[k] for k in keys)][(r["strategy"], r["maneuver"])] = _ts(r)
    bad = [f"[{g}] {b}" for g, times in groups.items() for b in _bands(times)]
    return not bad, f"band failures: {bad or 'none'}"


def latency(path: Path) -> tuple[bool, str]:
    return _band_sweep(path, "exchange")


def jitter(path: Path) -> tuple[bool, str]:
    return _band_sweep(path, "jitter_seed", "exchange")


def mpc_rate(path: Path) -> tuple[bool, str]:
    return _band_sweep(path, "mpc_hz", "exchange")


def seeds(path: Path) -> tuple[bool, str]:
    groups: dict[tuple[str, str], dict[tuple[str, str], float | None]] = defaultdict(dict)
    for r in _rows(path):
        groups[(r["imu_seed"], r["camera_seed"])][(r["strategy"], r["maneuver"])] = _ts(r)
    held: dict[str, int] = defaultdict(int)
    for times in groups.values():
        for maneuver in ("0to30", "90to30"):
            sub = {k: v for k, v in times.items() if k[1] == maneuver}
            cam30, ekf = sub[("mpc_cam30", maneuver)], sub[("mpc_ekf_cam1", maneuver)]
            order = cam30 is not None and ekf is not None and cam30 < ekf
            rest = sub[("onoff", maneuver)] is None and sub[("mpc_cam5", maneuver)] is None
            held[maneuver] += int(order and rest)
    n = len(groups)
    ok = all(held[m] >= SEED_PAIRS_REQUIRED for m in ("0to30", "90to30"))
    return (
        ok,
        f"ordering held in {held['0to30']}/{n} (0->30) and {held['90to30']}/{n} (90->30) seed pairs",
    )


def targets(path: Path) -> tuple[bool, str]:
    missed = [
        f"{r['strategy']} {r['maneuver']} {r['target_deg']} deg"
        for r in _rows(path)
        if _ts(r) is None
    ]
    n = len(_rows(path))
    return not missed, f"{n - len(missed)}/{n} settle; not settled: {missed or 'none'}"


def _in_cam30_band(times: list[float | None]) -> bool:
    """Every case settled, each within the camera 30 Hz band."""
    return all(t is not None and CAM30_BAND_S[0] <= t <= CAM30_BAND_S[1] for t in times)


def _period(r: dict[str, str]) -> str:
    """The MPC period of a row: its fixed rate, or its jittered period range."""
    rate, jitter = float(r["mpc_hz"]), float(r["jitter_s"])
    if jitter == 0.0:
        return f"{rate:g} Hz"
    return f"{1e3 / rate:g}-{1e3 / rate + 1e3 * jitter:g} ms"


def _times_by(rows: list[dict[str, str]], column: str) -> dict[str, list[float | None]]:
    """The settling times of ``rows`` grouped by the value of ``column``, in row order."""
    by: dict[str, list[float | None]] = defaultdict(list)
    for r in rows:
        by[r[column]].append(_ts(r))
    return by


def _span(known: list[float], digits: int) -> str:
    """The range of the settled times ``known``, or "none"."""
    return f"{min(known):.{digits}f}-{max(known):.{digits}f} s" if known else "none"


def _spans(rows: list[dict[str, str]]) -> str:
    """The settling times of ``rows`` by target."""
    spans = []
    for target, times in _times_by(rows, "target_deg").items():
        known = [t for t in times if t is not None]
        spans.append(f"{target} deg {_span(known, 1)} ({len(known)}/{len(times)})")
    return ", ".join(spans)


def rate_targets(path: Path) -> tuple[bool, str]:
    """Every target settles at every MPC rate, fixed or jittered; the unsettled cases, and
    the settling times by target at the slowest fixed rate and with the jittered period."""
    rows = _rows(path)
    missed = [
        f"{r['strategy']} {r['maneuver']} {r['target_deg']} deg {_period(r)}"
        for r in rows
        if _ts(r) is None
    ]
    fixed = [r for r in rows if float(r["jitter_s"]) == 0.0]
    slow = min(float(r["mpc_hz"]) for r in fixed)
    text = f"{len(rows) - len(missed)}/{len(rows)} settle; not settled: {missed or 'none'}"
    text += f"; at {slow:g} Hz: " + _spans([r for r in fixed if float(r["mpc_hz"]) == slow])
    for period in sorted({_period(r) for r in rows} - {_period(r) for r in fixed}):
        text += f"; {period}: " + _spans([r for r in rows if _period(r) == period])
    return not missed, text


def horizon(path: Path) -> tuple[bool, str]:
    """Camera 30 Hz and the EKF settle within the trial at every horizon; the settling
    times by horizon, and how many lie in the camera 30 Hz band."""
    parts, ok = [], True
    for n_p, times in _times_by(_rows(path), "N_p").items():
        known = [t for t in times if t is not None]
        ok = ok and len(known) == len(times)
        banded = sum(CAM30_BAND_S[0] <= t <= CAM30_BAND_S[1] for t in known)
        parts.append(
            f"N_p {n_p}: {_span(known, 2)} ({len(known)}/{len(times)} settled, {banded} in "
            f"{CAM30_BAND_S[0]:g}-{CAM30_BAND_S[1]:g} s)"
        )
    return ok, "; ".join(parts)


def torque_scale(path: Path) -> tuple[bool, str]:
    """Camera 30 Hz and the EKF within the 2-6 s band at every plant alpha; the settling
    times by alpha."""
    parts, ok = [], True
    for alpha, times in _times_by(_rows(path), "plant_alpha").items():
        known = [t for t in times if t is not None]
        ok = ok and _in_cam30_band(times)
        parts.append(f"alpha {alpha}: {_span(known, 2)} ({len(known)}/{len(times)} settled)")
    return ok, "; ".join(parts)


def acc_offset(path: Path) -> tuple[bool, str]:
    """The fusion cost (EKF minus camera 30 Hz) over the accelerometer offsets."""
    rows = _rows(path)
    ref = {r["maneuver"]: _ts(r) for r in rows if r["strategy"] == "mpc_cam30"}
    lo, hi = FUSION_COST_BAND_S
    parts, ok = [], True
    for maneuver in sorted(ref):
        ekf = [r for r in rows if r["strategy"] == "mpc_ekf_cam1" and r["maneuver"] == maneuver]
        base = ref[maneuver]
        costs = [None if _ts(r) is None or base is None else _ts(r) - base for r in ekf]  # type: ignore[operator]
        known = [c for c in costs if c is not None]
        inside = sum(1 for c in known if lo <= c <= hi)
        ok = ok and inside == len(costs)
        span = f"{min(known):.2f} to {max(known):.2f} s" if known else "none"
        parts.append(
            f"{maneuver}: fusion cost {span}, within {lo:g}-{hi:g} s in {inside}/{len(costs)}, "
            f"not settled {len(costs) - len(known)}"
        )
    return ok, "; ".join(parts)


def _threshold(frac: dict[float, float]) -> bool:
    """The settled rates (all seeds) form one high-rate block holding 30 Hz, not 5 Hz."""
    inside = [f for f in frac if frac[f] == 1.0]
    block = bool(inside) and all(frac[f] == 1.0 for f in frac if f >= min(inside))
    return block and frac.get(30.0) == 1.0 and frac.get(5.0, 1.0) < 1.0


def _settled_fraction(rows: list[dict[str, str]]) -> dict[float, float]:
    """Camera rate (Hz, ascending) -> share of its rows that settled."""
    settled: dict[float, list[bool]] = defaultdict(list)
    for r in rows:
        settled[float(r["camera_hz"])].append(_ts(r) is not None)
    return {f: sum(v) / len(v) for f, v in sorted(settled.items())}


def camera_rate(path: Path) -> tuple[bool, str]:
    frac = _settled_fraction(_rows(path))
    text = ", ".join(f"{f:g} Hz {x:.0%}" for f, x in frac.items())
    return _threshold(frac), f"settled fraction: {text}"


def feedback_gain(path: Path) -> tuple[bool, str]:
    """Whether some feedback strength and bandwidth gives the camera-rate threshold, with
    camera 30 Hz in its 2-6 s band and settled with a 33 ms latency in Jacobi order; the
    figures of every design."""
    groups: dict[tuple[str, str, str], list[dict[str, str]]] = defaultdict(list)
    for r in _rows(path):
        groups[(r["damping_ratio"], r["feedback_cutoff_hz"], r["q_theta_scale"])].append(r)
    reached, linear, parts = [], [], []
    for (zeta, cutoff, scale), rows in groups.items():
        noisy = [r for r in rows if float(r["camera_noise_deg"]) > 0.0]
        quiet = [r for r in rows if float(r["camera_noise_deg"]) == 0.0]
        plain = [r for r in noisy if float(r["camera_latency_s"]) == 0.0]
        delayed = [r for r in noisy if float(r["camera_latency_s"]) > 0.0]
        frac = _settled_fraction(plain)
        delay_ok = all(_ts(r) is not None for r in delayed)
        at30 = [r for r in plain if float(r["camera_hz"]) == 30.0]
        times = [_ts(r) for r in at30]
        known = [t for t in times if t is not None]
        in_band = _in_cam30_band(times)
        name = f"zeta {zeta} low-pass {float(cutoff):g} Hz Q_theta x{float(scale):g}"
        if _threshold(frac) and delay_ok and in_band:
            reached.append(name)
        rates = ",".join(f"{f:g}" for f, x in frac.items() if x == 1.0) or "none"
        span = f"{min(known):.1f}-{max(known):.1f} s" if known else "not settled"
        residual = max(float(r["residual_p2p_deg"]) for r in at30)
        quiet_residual = max(float(r["residual_p2p_deg"]) for r in quiet)
        rho5 = max(float(r["rho_per_sample"]) for r in plain if float(r["camera_hz"]) == 5.0)
        rho33 = max(float(r["rho_per_sample"]) for r in delayed)
        if rho5 >= LEAVE_BAND_RADIUS and rho33 < 1.0:
            linear.append(name)
        parts.append(
            f"{name}: settles at {rates} Hz, 33 ms {'settles' if delay_ok else 'does not'}, "
            f"30 Hz {span} (residual {residual:.1f} deg, {quiet_residual:.1f} deg without "
            f"the camera's noise), 5 Hz rho {rho5:.4f}, 30 Hz at 33 ms rho {rho33:.4f}"
        )
    window = (
        f"linear window (5 Hz rho >= {LEAVE_BAND_RADIUS:.4f}, 30 Hz at 33 ms rho < 1): "
        f"{linear or 'none'}"
    )
    return bool(reached), f"threshold reached by: {reached or 'none'}; {window}; " + "; ".join(
        parts
    )


def _stress_case(r: dict[str, str]) -> str:
    """One ``stress`` row, named by what was drawn."""
    period = "100-150 ms" if float(r["jitter_s"]) > 0.0 else f"{float(r['mpc_hz']):g} Hz"
    return (
        f"{r['strategy']} {r['maneuver']} {float(r['target_deg']):g} deg {period} "
        f"{float(r['camera_latency_s']) * 1e3:g} ms {r['exchange']}"
    )


def stress(path: Path) -> tuple[bool, str]:
    """Every joint draw settles within the trial; by pattern (the diagonal pair within
    its reach, the blend beyond): how many settle, in the 2-6 s band, the median and the
    slowest settling time; the unsettled draws."""
    rows = _rows(path)
    missed = [_stress_case(r) for r in rows if _ts(r) is None]
    parts = []
    for pattern in ("diagonal", "blend"):
        group = [r for r in rows if r["pattern"] == pattern]
        if not group:
            continue
        known = sorted(((t, r) for r in group if (t := _ts(r)) is not None), key=lambda p: p[0])
        targets = [float(r["target_deg"]) for r in group]
        text = (
            f"{pattern} ({min(targets):g}-{max(targets):g} deg): {len(known)}/{len(group)} settle"
        )
        if known:
            times = [t for t, _ in known]
            lo, hi = CAM30_BAND_S
            band = sum(1 for t in times if lo <= t <= hi)
            text += (
                f", {band} in {lo:g}-{hi:g} s, median {float(np.median(times)):.2f} s, "
                f"slowest {times[-1]:.2f} s ({_stress_case(known[-1][1])})"
            )
        parts.append(text)
    return not missed, "; ".join(parts) + f"; not settled: {missed or 'none'}"


VERDICTS: dict[str, Callable[[Path], tuple[bool, str]]] = {
    "exchange": exchange,
    "substep": substep,
    "latency": latency,
    "jitter": jitter,
    "mpc_rate": mpc_rate,
    "horizon": horizon,
    "camera_rate": camera_rate,
    "seeds": seeds,
    "targets": targets,
    "rate_targets": rate_targets,
    "command_ramp": rate_targets,
    "torque_scale": torque_scale,
    "acc_offset": acc_offset,
    "feedback_gain": feedback_gain,
    "stress": stress,
}


def write_summary(out: Path, pending: tuple[str, ...] = ()) -> None:
    """``out/summary.md``: the verdict of every sweep table in ``out``.

    Every table in the folder is judged, so a partial re-run keeps the verdicts of the
    sweeps it did not repeat. A table that is not its sweep's as this version writes it
    is refused (:func:`table_problem`), or left out if its sweep is one of ``pending``,
    those this run has still to write.
    """
    check_tables(out, skip=pending)
    lines = ["| sweep | verdict | figures |", "| --- | --- | --- |"]
    for name in SWEEPS:
        path = out / f"{name}.csv"
        # check_tables has vouched for every table but the pending sweeps'
        if path.is_file() and (name not in pending or table_problem(path, name) is None):
            ok, text = VERDICTS[name](path)
            lines.append(f"| {name} | {'pass' if ok else 'FAIL'} | {text} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
