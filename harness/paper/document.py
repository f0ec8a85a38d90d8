"""The reproduction's report: index.html and README.md, the JSON files and the figures.

:func:`write_report` writes into the output folder

* ``index.html`` and ``README.md`` (the same content, :func:`build_document`): the
  trajectory figures in the manner of the paper's Figs. 8 and 9, coil currents, EKF
  estimate against truth with the camera samples, the table of settling time,
  overshoot, IAE and peak current beside the paper's values, the claims and the
  parameter set with its sources;
* ``metrics.json`` (one object per scenario: ``scenario``, ``strategy``, ``maneuver``
  and the metrics of ``capsule-cosim run``, without the wall-clock figures, so the
  same seeds give the same file), ``claims.json``
  (:mod:`capsule_cosim.harness.paper.claims`), ``timing.json`` (wall-clock times) and
  the PNG figures.

:func:`summary_text` is the same results table and one line per claim for a terminal.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capsule_cosim.components.parameters import ScheduleParams
from capsule_cosim.harness.paper import claims as claims_mod
from capsule_cosim.harness.paper import figures as report_plots
from capsule_cosim.harness.paper.parameters import parameter_tables
from capsule_cosim.harness.paper.report import (
    Block,
    BulletList,
    Cell,
    Code,
    Figure,
    Heading,
    Link,
    Paragraph,
    Strong,
    Table,
    cell,
    para,
    render_html,
    render_markdown,
)
from capsule_cosim.harness.paper.worker import ScenarioRun
from capsule_cosim.harness.run.metrics import SETTLING_BAND_DEG

TITLE = "capsule-cosim: reproduction of the paper's pitch-control experiments"
FIGURES = {
    "0to30": "pitch_0to30.png",
    "90to30": "pitch_90to30.png",
    "currents": "coil_currents.png",
    "ekf": "ekf_estimate.png",
}
"""Figure key -> file name in the output folder."""
OUTPUT_FILES = ("index.html", "README.md", "metrics.json", "claims.json", "timing.json")
"""The files besides the figures."""


@dataclass(frozen=True)
class Settings:
    """How the reproduction was run (for the report's first paragraphs).

    Attributes
    ----------
    backend : str
        Slave backend.
    stop_time : float
        Stop time of every scenario, s.
    jobs : int
        Worker processes used.
    wall_s : float
        Wall-clock time of all runs, s.
    band_deg : float
        Settling band half-width, deg.
    control_start : float
        Control start ``t0``, s.
    notes : tuple of str
        Paragraphs about the inputs and failed runs.
    exchange : str
        Data-exchange order of the master.
    native : bool
        The scenarios ran with native physics (``--native``).
    """

    backend: str
    stop_time: float
    jobs: int
    wall_s: float
    band_deg: float = SETTLING_BAND_DEG
    control_start: float = ScheduleParams.control_start_s
    notes: tuple[str, ...] = ()
    exchange: str = "gauss-seidel"
    native: bool = False


def _fmt(v: Any, digits: int = 2, unit: str = "") -> str:
    """A number with ``digits`` decimals and its unit; '-' if absent."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{float(v):.{digits}f}{(' ' + unit) if unit else ''}"


def _settling_text(m: Mapping[str, Any]) -> str:
    """Settling time of a metrics object as table text."""
    if not m.get("completed", True):
        return "failed"
    ts = m.get("settling_time_s")
    if ts is not None:
        return f"{ts:.2f} s"
    horizon = float(m.get("stop_time_s") or 0.0) - float(m.get("control_start_s") or 0.0)
    return f"not settled within {horizon:.1f} s"


def results_rows(metrics: Sequence[Mapping[str, Any]]) -> list[tuple[str, ...]]:
    """The comparison table: one row per scenario, simulated beside the paper's values."""
    rows: list[tuple[str, ...]] = []
    for m in metrics:
        s, man = m["strategy"], m["maneuver"]
        rows.append(
            (
                claims_mod.STRATEGY_LABELS.get(s, s),
                claims_mod.MANEUVER_LABELS.get(man, man),
                _settling_text(m),
                claims_mod.PAPER_SETTLING.get((s, man), "-"),
                _fmt(m.get("overshoot_deg"), 1, "deg"),
                _fmt(m.get("iae_deg_s"), 1, "deg s"),
                _fmt(m.get("peak_current_a"), 3, "A"),
                _fmt(m.get("estimate_rms_deg"), 2, "deg"),
                _fmt(m.get("final_theta_deg"), 1, "deg"),
                claims_mod.PAPER_BEHAVIOUR.get(s, ""),
            )
        )
    return rows


RESULT_HEADER = (
    "strategy",
    "maneuver",
    "settling time (sim)",
    "settling time (paper)",
    "overshoot",
    "IAE",
    "peak current",
    "estimate RMS error",
    "final pitch",
    "paper: behaviour",
)


def build_document(
    metrics: Sequence[Mapping[str, Any]],
    claims: Sequence[Mapping[str, Any]],
    settings: Settings,
) -> list[Block]:
    """The report as blocks (rendered to index.html and README.md).

    Parameters
    ----------
    metrics : sequence of mapping
        The ``metrics.json`` list.
    claims : sequence of mapping
        The ``claims.json`` list (:func:`capsule_cosim.harness.paper.claims.evaluate_claims`).
    settings : Settings
        How the reproduction was run.

    Returns
    -------
    list of Block
        Headings, paragraphs, tables and figures, in reading order.
    """
    n_pass = sum(1 for c in claims if c["status"] == "pass")
    n_fail = sum(1 for c in claims if c["status"] == "fail")
    n_inc = len(claims) - n_pass - n_fail
    blocks: list[Block] = [
        para(
            "The eight scenarios of the paper (four control and sensing strategies, two "
            "maneuvers, section IV-B) simulated by the multi-rate FMI 2.0 co-simulation "
            f"master with the {settings.backend} backend in {settings.exchange} exchange, "
            f"{settings.stop_time:g} s each, "
            f"control from t = {settings.control_start:g} s, settling band "
            f"±{settings.band_deg:g} deg. Every number below comes from these runs "
            "(",
            Link("metrics.json", "metrics.json"),
            ", ",
            Link("claims.json", "claims.json"),
            "); the parameter set used is listed at the end with the source of each value.",
        ),
        para(
            Strong(f"Claims: {n_pass} pass, {n_fail} fail, {n_inc} inconclusive"),
            f" of {len(claims)} testable claims. Regenerate with ",
            Code(
                f"capsule-cosim reproduce --backend {settings.backend} --exchange "
                f"{settings.exchange} --stop-time {settings.stop_time:g}"
                + (" --native" if settings.native else "")
            ),
            f" ({settings.jobs} worker processes took {settings.wall_s:.1f} s).",
        ),
    ]
    for note in settings.notes:
        blocks.append(para(note))
    blocks += [
        Heading("Settling time, overshoot, IAE and peak current", 2, "results"),
        Table(
            RESULT_HEADER,
            tuple(tuple(cell(x) for x in row) for row in results_rows(metrics)),
            "Simulated metrics beside the paper's reported values (V-C, V-D); settling "
            "time counted from the control start",
            "results-table",
        ),
        Heading("The paper's claims", 2, "claims"),
        Table(
            ("claim", "paper", "criterion", "simulated", "notes", "result"),
            tuple(
                (
                    cell(c["claim"]),
                    cell(c["source"]),
                    cell(c["criterion"]),
                    cell(c["figure"]),
                    cell("; ".join(c["notes"]) or "-"),
                    Cell((c["status"],), c["status"]),
                )
                for c in claims
            ),
            "Each verdict is computed from metrics.json (harness/paper/claims.py)",
            "claims-table",
        ),
        Paragraph(("Not testable from the simulated metrics:",)),
        BulletList(tuple((t,) for t in claims_mod.NOT_TESTABLE)),
        Heading("Pitch trajectories", 2, "trajectories"),
        Figure(
            FIGURES["0to30"],
            "pitch, 0 to 30 deg, four strategies",
            "0 -> 30 deg (cf. the paper's Fig. 8): pitch of the four strategies, the "
            f"±{settings.band_deg:g} deg band about the target and the control start.",
        ),
        Figure(
            FIGURES["90to30"],
            "pitch, 90 to 30 deg, four strategies",
            "90 -> 30 deg (cf. the paper's Fig. 9), with the 0.3 A pre-actuation of the "
            "diagonal pair before the control start shaded.",
        ),
        Heading("Coil currents", 2, "currents"),
        Figure(
            FIGURES["currents"],
            "coil currents of every scenario",
            "Driver currents i1..i4 (A) of every strategy and maneuver.",
        ),
        Heading("EKF estimate against truth", 2, "ekf"),
        Figure(
            FIGURES["ekf"],
            "EKF estimate, true pitch and camera samples",
            "MPC + EKF with the camera held at 1 Hz: true pitch, EKF estimate and the held "
            "camera samples (circles); below, the estimation error with the filter's "
            "±2 sigma band.",
        ),
        Heading("Parameter set", 2, "parameters"),
        para(
            "Every parameter of the components (",
            Code("components/parameters/"),
            ", ",
            Code("components/geometry.py"),
            ") as used by the scenarios, with its unit and source: paper (section), "
            "datasheet, derived, assumed or calibrated.",
        ),
    ]
    for title, rows in parameter_tables():
        blocks.append(
            Table(
                ("name", "value", "unit", "description", "source"),
                tuple(tuple(cell(x) for x in r) for r in rows),
                title,
            )
        )
    blocks += [
        Heading("Files", 2, "files"),
        BulletList(
            (
                (Link("metrics.json", "metrics.json"), ": one object per scenario"),
                (Link("claims.json", "claims.json"), ": one object per claim"),
                (Link("timing.json", "timing.json"), ": wall-clock times"),
                *((Link(f, f),) for f in FIGURES.values()),
            )
        ),
    ]
    return blocks


def write_report(
    out: Path,
    runs: Mapping[str, ScenarioRun],
    settings: Settings,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Write every output file into ``out`` (the JSON files, the figures, the document).

    Parameters
    ----------
    out : Path
        Existing output folder.
    runs : mapping
        Scenario name -> :class:`ScenarioRun`, in report order.
    settings : Settings
        How the reproduction was run.

    Returns
    -------
    tuple of list
        (metrics, claims): the contents of ``metrics.json`` and ``claims.json``.
    """
    metrics = [dict(r.metrics) for r in runs.values()]
    claims = claims_mod.evaluate_claims(metrics)
    _write_json(out / "metrics.json", metrics)
    _write_json(out / "claims.json", claims)
    timing = {
        "backend": settings.backend,
        "exchange": settings.exchange,
        "jobs": settings.jobs,
        "wall_time_s": settings.wall_s,
        "scenarios": {
            r.name: {
                "wall_time_s": r.wall_s,
                "real_time_factor": r.sim_s / r.wall_s if r.wall_s > 0 else None,
            }
            for r in runs.values()
        },
    }
    _write_json(out / "timing.json", timing)

    by_key = {(r.strategy, r.maneuver): r for r in runs.values()}
    labels = {**claims_mod.STRATEGY_LABELS, **claims_mod.MANEUVER_LABELS}
    any_run = next(iter(runs.values()))
    for m in claims_mod.MANEUVERS:
        # every figure is drawn, empty where no scenario of it ran (an interruption)
        sel = {s: by_key[(s, m)] for s in claims_mod.STRATEGIES if (s, m) in by_key}
        first = next(iter(sel.values()), any_run)
        report_plots.plot_maneuver(
            {s: r.series for s, r in sel.items()},
            out / FIGURES[m],
            f"Pitch, {claims_mod.MANEUVER_LABELS[m]} (simulated, {settings.backend})",
            labels,
            first.ref,
            first.control_start,
            settings.band_deg,
            first.preact if sel else None,
        )
    report_plots.plot_currents(
        {k: r.series for k, r in by_key.items()},
        out / FIGURES["currents"],
        claims_mod.STRATEGIES,
        claims_mod.MANEUVERS,
        labels,
        any_run.control_start,
    )
    ekf = {
        m: by_key[("mpc_ekf_cam1", m)].series
        for m in claims_mod.MANEUVERS
        if ("mpc_ekf_cam1", m) in by_key
    }
    report_plots.plot_estimate(
        ekf,
        out / FIGURES["ekf"],
        "MPC + EKF, camera 1 Hz",
        labels,
        any_run.ref,
        any_run.control_start,
        settings.band_deg,
    )
    blocks = build_document(metrics, claims, settings)
    (out / "index.html").write_text(render_html(TITLE, blocks), encoding="utf-8")
    (out / "README.md").write_text(render_markdown(TITLE, blocks), encoding="utf-8")
    return metrics, claims


def _write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON (no NaN or infinity)."""
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")


def summary_text(metrics: Sequence[Mapping[str, Any]], claims: Sequence[Mapping[str, Any]]) -> str:
    """The terminal summary: the results table and one line per claim."""
    header = ("scenario", "settling (sim)", "paper", "overshoot", "IAE", "peak i")
    rows = [
        (
            str(m["scenario"]),
            _settling_text(m),
            claims_mod.PAPER_SETTLING.get((m["strategy"], m["maneuver"]), "-"),
            _fmt(m.get("overshoot_deg"), 1, "deg"),
            _fmt(m.get("iae_deg_s"), 1, "deg s"),
            _fmt(m.get("peak_current_a"), 3, "A"),
        )
        for m in metrics
    ]
    widths = [max(len(r[i]) for r in (header, *rows)) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.append("")
    width = max(len(c["id"]) for c in claims) if claims else 0
    for c in claims:
        lines.append(f"{c['status'].upper():<12} {c['id']:<{width}}  {c['figure']}")
    return "\n".join(lines)
