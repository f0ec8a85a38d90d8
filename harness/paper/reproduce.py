"""``capsule-cosim reproduce``: the paper's eight scenarios, figures, table and claims.

Builds what is missing or stale (the FMUs and ``.ssp`` archives, for the FMU backend),
runs ``{onoff, mpc_cam30, mpc_cam5, mpc_ekf_cam1} x {0to30, 90to30}`` in parallel
worker processes and writes into the output folder (default ``report/``):

* ``index.html`` and ``README.md`` (the same content): the trajectory figures in the
  manner of the paper's Figs. 8 and 9, coil currents, EKF estimate against truth with
  the camera samples, the table of settling time, overshoot, IAE and peak current
  beside the paper's values, the claims and the parameter set with its sources;
* ``metrics.json`` (one object per scenario: ``scenario``, ``strategy``, ``maneuver``
  and the metrics of ``capsule-cosim run``, without the wall-clock figures, so the
  same seeds give the same file), ``claims.json`` (:mod:`capsule_cosim.harness.paper.claims`),
  ``timing.json`` (wall-clock times) and the PNG figures.

A failing claim is a finding, not an error: the exit status is 0 once everything is
written. A simulation that fails is an error (exit 2) after the report is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
from capsule_cosim.harness.master import TimeError, UserError, to_fraction
from capsule_cosim.harness.paper import claims as claims_mod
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
from capsule_cosim.harness.run.progress import SimTimeBar
from capsule_cosim.harness.scenarios.resolve import log_stderr, prepare_inputs

TITLE = "capsule-cosim: reproduction of the paper's pitch-control experiments"
FIGURES = {
    "0to30": "pitch_0to30.png",
    "90to30": "pitch_90to30.png",
    "currents": "coil_currents.png",
    "ekf": "ekf_estimate.png",
}
"""Figure key -> file name in the output folder."""
OUTPUT_FILES = ("index.html", "README.md", "metrics.json", "claims.json", "timing.json")
KEPT_SERIES = (
    "time",
    "plant.theta",
    "estimator.theta_hat",
    "estimator.var_theta",
    "camera.theta_cam",
    "camera.frame",
    *(f"driver.i{k}" for k in range(1, 5)),
)
"""Recorded series returned by a worker (for the figures)."""
WALL_CLOCK_KEYS = ("wall_time_s", "real_time_factor")
"""Run figures that differ from run to run: in ``timing.json``, not in ``metrics.json``."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim reproduce``."""
    from capsule_cosim.harness.run.assemble import BACKENDS

    parser.add_argument(
        "--out", type=Path, default=Path("report"), help="output folder (default report/)"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="worker processes (default: the number of cores; 1 runs in this process)",
    )
    parser.add_argument("--backend", choices=BACKENDS, default="fmu", help="slave backend")
    parser.add_argument(
        "--stop-time", type=str, default=None, help="stop time, s (default: the scenarios', 20 s)"
    )
    parser.add_argument(
        "--regenerate-sources",
        action="store_true",
        help="rewrite ssp_scenarios/<name>/ from components/parameters.py when they differ "
        "(default: run scenarios generated from the code, leaving the committed ones)",
    )


# ------------------------------------------------------------------ inputs


# ------------------------------------------------------------------ running
@dataclass
class ScenarioRun:
    """What a worker sends back for one scenario.

    Attributes
    ----------
    name, strategy, maneuver, backend : str
        Identification.
    metrics : dict
        The ``metrics.json`` object (deterministic content).
    series : dict of str to ndarray
        The recorded series needed by the figures (s, rad, A).
    ref : float
        Target pitch, rad.
    control_start : float
        Control start, s.
    preact : tuple of float or None
        Pre-actuation window, s.
    wall_s : float
        Wall-clock time of the simulation loop, s.
    sim_s : float
        Simulated time reached, s.
    error : str or None
        The failure that stopped the run.
    """

    name: str
    strategy: str
    maneuver: str
    backend: str
    metrics: dict[str, Any]
    series: dict[str, np.ndarray]
    ref: float
    control_start: float
    preact: tuple[float, float] | None
    wall_s: float
    sim_s: float
    error: str | None = None


_PROGRESS_QUEUE: Any = None


def _init_worker(q: Any) -> None:
    """Pool initializer: where workers report simulated time."""
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = q


def run_scenario(
    name: str,
    source: str,
    backend: str,
    stop_time: Fraction | None,
    progress: Callable[[str, float], None] | None = None,
) -> ScenarioRun:
    """Run one paper scenario and compute its metrics (also the worker function).

    Parameters
    ----------
    name : str
        Scenario name, e.g. ``mpc_cam30_0to30``.
    source : str
        Archive or source folder.
    backend : {'fmu', 'inprocess'}
        Slave backend.
    stop_time : Fraction or None
        Stop time, s (default: the scenario's).
    progress : callable or None
        Called with (name, simulated time); default: the pool's queue, if any.
    """
    from capsule_cosim.harness.run.assemble import run_loaded
    from capsule_cosim.harness.run.metrics import compute_metrics
    from capsule_cosim.harness.run.session import controller_settings
    from capsule_cosim.harness.scenarios.catalogue import parse_name
    from capsule_cosim.harness.ssp import load_scenario

    strategy, maneuver = parse_name(name)
    report: Callable[[float], None] | None = None
    if progress is not None:
        cb = progress

        def report(t: float) -> None:
            cb(name, t)

    elif _PROGRESS_QUEUE is not None:
        q = _PROGRESS_QUEUE

        def report(t: float) -> None:
            q.put((name, t))

    loaded = load_scenario(source, backend=backend)
    try:
        result = run_loaded(loaded, backend, stop_time=stop_time, progress=report)
        ref, t0 = controller_settings(loaded)
        ctl = loaded.scenario.component("controller")
        pre_i = float(ctl.parameter("preact_current", 0.0) or 0.0)  # type: ignore[arg-type]
        pre_d = float(ctl.parameter("preact_duration_s", 0.0) or 0.0)  # type: ignore[arg-type]
    finally:
        loaded.cleanup()
    data = result.data
    computed = compute_metrics(data, ref, t0) if data["time"].size else {}
    metrics: dict[str, Any] = {
        "scenario": name,
        "strategy": strategy,
        "maneuver": maneuver,
        "backend": backend,
        **computed,
        "completed": result.error is None,
        "error": None if result.error is None else str(result.error),
    }
    return ScenarioRun(
        name=name,
        strategy=strategy,
        maneuver=maneuver,
        backend=backend,
        metrics=metrics,
        series={k: np.asarray(data[k]) for k in KEPT_SERIES if k in data},
        ref=ref,
        control_start=t0,
        preact=(t0 - pre_d, t0) if pre_i != 0.0 and pre_d > 0.0 else None,
        wall_s=result.wall_s,
        sim_s=result.sim_s,
        error=metrics["error"],
    )


def default_jobs() -> int:
    """Cores available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_all(
    sources: Mapping[str, Path],
    backend: str,
    stop_time: Fraction | None,
    jobs: int,
    bar: SimTimeBar | None = None,
) -> dict[str, ScenarioRun]:
    """Run the scenarios, ``jobs`` at a time in worker processes (in-process if 1).

    Parameters
    ----------
    sources : mapping
        Scenario name -> archive or folder, in report order.
    backend : {'fmu', 'inprocess'}
        Slave backend.
    stop_time : Fraction or None
        Stop time, s.
    jobs : int
        Worker processes.
    bar : SimTimeBar or None
        Progress display.

    Returns
    -------
    dict
        Scenario name -> :class:`ScenarioRun`, in the order of ``sources``.
    """
    results: dict[str, ScenarioRun] = {}
    if jobs <= 1:
        for name, src in sources.items():
            results[name] = run_scenario(
                name, str(src), backend, stop_time, bar.update if bar else None
            )
            if bar:
                bar.finish(name)
        return {n: results[n] for n in sources}
    ctx = multiprocessing.get_context("spawn")
    q: Any = ctx.Queue() if bar is not None else None
    stop_reader = threading.Event()

    def reader() -> None:
        """Forward the workers' (name, time) reports to the bar."""
        while not stop_reader.is_set():
            try:
                name, t = q.get(timeout=0.1)
            except queue.Empty:
                continue
            if bar is not None:
                bar.update(name, t)

    thread = threading.Thread(target=reader, daemon=True) if q is not None else None
    if thread is not None:
        thread.start()
    try:
        with ProcessPoolExecutor(
            max_workers=min(jobs, len(sources)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(q,),
        ) as pool:
            futures: dict[Future[ScenarioRun], str] = {
                pool.submit(run_scenario, name, str(src), backend, stop_time): name
                for name, src in sources.items()
            }
            pending = set(futures)
            try:
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        name = futures[f]
                        results[name] = f.result()
                        if bar:
                            bar.finish(name)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    finally:
        stop_reader.set()
        if thread is not None:
            thread.join(timeout=2.0)
    return {n: results[n] for n in sources}


# ------------------------------------------------------------------ parameters
def _fmt_value(value: Any, unit: str) -> str:
    """A parameter value for the table (rad also in deg)."""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = f"{value:.6g}"
        if unit == "rad" and value != 0.0:
            text += f" ({math.degrees(value):.4g} deg)"
        return text
    if value == "":
        return "(empty)"
    return str(value)


def _doc_entries(cls: type) -> dict[str, str]:
    """``name -> description`` from a numpydoc ``Parameters`` section."""
    doc = (cls.__doc__ or "").splitlines()
    out: dict[str, str] = {}
    current: list[str] = []
    in_params = False
    for line in doc:
        s = line.strip()
        if s == "Parameters":
            in_params = True
            continue
        if not in_params or set(s) == {"-"}:
            continue
        if line.startswith("    ") and not line.startswith("        ") and " : " in s:
            current = [n.strip() for n in s.split(" : ")[0].split(",")]
            for n in current:
                out[n] = ""
        elif s and current:
            for n in current:
                out[n] = (out[n] + " " + s).strip()
    return out


def _describe(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any, str, str, str]]:
    """(name, value, unit, description, source) of a parameter set, geometry expanded."""
    from capsule_cosim.components.base import Parameters

    if isinstance(obj, Parameters):
        items: Iterator[tuple[str, Any, str, str, str]] = obj.describe()
    else:
        docs = _doc_entries(type(obj))
        where = f"components/geometry.py, {type(obj).__name__}"
        items = (
            (f.name, getattr(obj, f.name), "", docs.get(f.name, ""), where)
            for f in dataclasses.fields(obj)
        )
    for name, value, unit, desc, source in items:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from _describe(value, f"{prefix}{name}.")
        else:
            yield (f"{prefix}{name}", value, unit, desc, source)


def parameter_tables() -> list[tuple[str, list[tuple[str, str, str, str, str]]]]:
    """The parameter set of the eight scenarios, one table per parameter class.

    A value that differs between scenarios is listed with the scenarios using it.

    Returns
    -------
    list
        (title, rows) with rows (name, value, unit, description, source).
    """
    from capsule_cosim.components.closed_loop import MANEUVERS, STRATEGIES, paper_config

    groups: dict[tuple[str, str], dict[str, Any]] = {}
    for s in STRATEGIES:
        for m in MANEUVERS:
            cfg = paper_config(s, m)
            for role in ("plant", "driver", "imu", "camera", "estimator", "controller"):
                obj = getattr(cfg, role)
                groups.setdefault((role, type(obj).__name__), {})[f"{s}_{m}"] = obj
            groups.setdefault(("controller", "target"), {})[f"{s}_{m}"] = cfg
    roles = ("plant", "driver", "imu", "camera", "estimator", "controller")
    order = sorted(groups, key=lambda k: (roles.index(k[0]), k[1] == "target"))
    tables = []
    for role, cls in order:
        by_scenario = groups[(role, cls)]
        rows: dict[str, tuple[str, str, str, dict[str, list[str]]]] = {}
        for scen, obj in by_scenario.items():
            described: Iterator[tuple[str, Any, str, str, str]]
            if cls == "target":
                described = iter(
                    [
                        (
                            "theta_ref",
                            obj.theta_ref,
                            "rad",
                            "target pitch",
                            "paper IV-B: 30 deg",
                        )
                    ]
                )
            else:
                described = _describe(obj)
            for name, value, unit, desc, source in described:
                text = _fmt_value(value, unit)
                entry = rows.setdefault(name, (unit, desc, source, {}))
                entry[3].setdefault(text, []).append(scen)
        title = f"{role}: {cls}" if cls != "target" else "controller: target"
        out = []
        for name, (unit, desc, source, values) in rows.items():
            if len(values) == 1:
                value_text = next(iter(values))
            else:
                value_text = "; ".join(
                    f"{v} ({_scenario_set(scens, list(by_scenario))})"
                    for v, scens in values.items()
                )
            out.append((name, value_text, unit, desc, source))
        tables.append((f"{title} (used by {_scenario_set(list(by_scenario), None)})", out))
    return tables


def _scenario_set(scens: Sequence[str], universe: Sequence[str] | None) -> str:
    """Compact description of a set of scenario names."""
    from capsule_cosim.components.closed_loop import MANEUVERS, STRATEGIES

    everything = [f"{s}_{m}" for s in STRATEGIES for m in MANEUVERS]
    pool = list(universe) if universe is not None else everything
    chosen = set(scens)
    if chosen == set(pool) and universe is None and chosen == set(everything):
        return "all scenarios"
    if chosen == set(pool):
        return "all its scenarios"
    strategies = [s for s in STRATEGIES if {x for x in pool if x.startswith(s + "_")} <= chosen]
    strategies = [s for s in strategies if any(x.startswith(s + "_") for x in pool)]
    maneuvers = [m for m in MANEUVERS if {x for x in pool if x.endswith("_" + m)} <= chosen]
    maneuvers = [m for m in maneuvers if any(x.endswith("_" + m) for x in pool)]
    covered = {x for x in pool if any(x.startswith(s + "_") for s in strategies)}
    covered |= {x for x in pool if any(x.endswith("_" + m) for m in maneuvers)}
    if covered == chosen and (strategies or maneuvers):
        return ", ".join([*strategies, *(f"all {m}" for m in maneuvers)])
    return ", ".join(scens)


# ------------------------------------------------------------------ report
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


@dataclass
class Settings:
    """How the reproduction was run (for the report's first paragraph)."""

    backend: str
    stop_time: float
    jobs: int
    wall_s: float
    band_deg: float = 2.5
    control_start: float = 1.0
    notes: list[str] = field(default_factory=list)


def build_document(
    metrics: Sequence[Mapping[str, Any]],
    claims: Sequence[Mapping[str, Any]],
    settings: Settings,
) -> list[Block]:
    """The report as blocks (rendered to index.html and README.md)."""
    n_pass = sum(1 for c in claims if c["status"] == "pass")
    n_fail = sum(1 for c in claims if c["status"] == "fail")
    n_inc = len(claims) - n_pass - n_fail
    blocks: list[Block] = [
        para(
            "The eight scenarios of the paper (four control and sensing strategies, two "
            "maneuvers, section IV-B) simulated by the multi-rate FMI 2.0 co-simulation "
            f"master with the {settings.backend} backend, {settings.stop_time:g} s each, "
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
                f"capsule-cosim reproduce --backend {settings.backend} --stop-time "
                f"{settings.stop_time:g}"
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
            "Each verdict is computed from metrics.json (harness/claims.py)",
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
            Code("components/parameters.py"),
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
    """Write every output file into ``out``; returns (metrics, claims)."""
    from capsule_cosim.harness.paper import figures as report_plots

    metrics = [dict(r.metrics) for r in runs.values()]
    claims = claims_mod.evaluate_claims(metrics)
    _write_json(out / "metrics.json", metrics)
    _write_json(out / "claims.json", claims)
    timing = {
        "backend": settings.backend,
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
        sel = {s: by_key[(s, m)] for s in claims_mod.STRATEGIES if (s, m) in by_key}
        if not sel:
            continue
        first = next(iter(sel.values()))
        report_plots.plot_maneuver(
            {s: r.series for s, r in sel.items()},
            out / FIGURES[m],
            f"Pitch, {claims_mod.MANEUVER_LABELS[m]} (simulated, {settings.backend})",
            labels,
            first.ref,
            first.control_start,
            settings.band_deg,
            first.preact,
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


# ------------------------------------------------------------------ terminal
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


# ------------------------------------------------------------------ entry point
def parse_stop_time(text: str | None) -> Fraction | None:
    """``--stop-time`` as an exact fraction; UserError if not a positive time."""
    if text is None:
        return None
    try:
        stop = to_fraction(text)
    except TimeError as exc:
        raise UserError(f"--stop-time {text}: {exc}") from None
    if stop <= 0:
        raise UserError(f"--stop-time {text}: must be positive")
    return stop


def reproduce(
    out: Path,
    backend: str = "fmu",
    jobs: int | None = None,
    stop_time: Fraction | None = None,
    regenerate: bool = False,
    show_progress: bool | None = None,
    log: Callable[[str], None] = log_stderr,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, ScenarioRun]]:
    """Prepare, run the eight scenarios and write the report.

    Parameters
    ----------
    out : Path
        Output folder (created).
    backend : {'fmu', 'inprocess'}
        Slave backend.
    jobs : int or None
        Worker processes (default: the cores).
    stop_time : Fraction or None
        Stop time, s (default: the scenarios').
    regenerate : bool
        Rewrite stale scenario sources from the code.
    show_progress : bool or None
        Draw a progress bar (default: when stderr is a terminal).
    log : callable
        Receives the lines about building (default: stderr).

    Returns
    -------
    tuple
        (metrics, claims, runs).

    Raises
    ------
    UserError
        Bad options, an output folder that cannot be written, or a
        simulation that failed (after the report is written).
    """
    from capsule_cosim.harness.run.assemble import BACKENDS
    from capsule_cosim.harness.scenarios.catalogue import STOP_TIME

    if backend not in BACKENDS:
        raise UserError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    n_jobs = default_jobs() if jobs is None else jobs
    if n_jobs < 1:
        raise UserError(f"--jobs {jobs}: must be at least 1")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    inputs = prepare_inputs(backend, regenerate=regenerate, log=log)
    sources = inputs.sources
    stop_f = float(stop_time if stop_time is not None else STOP_TIME)
    progress = sys.stderr.isatty() if show_progress is None else show_progress
    bar = SimTimeBar(list(sources), stop_f) if progress else None
    t0 = time.perf_counter()
    try:
        runs = run_all(sources, backend, stop_time, n_jobs, bar)
    finally:
        if bar is not None:
            bar.close()
        inputs.cleanup()
    wall = time.perf_counter() - t0
    first = next(iter(runs.values()))
    settings = Settings(
        backend=backend,
        stop_time=float(first.metrics.get("stop_time_s") or stop_f),
        jobs=min(n_jobs, len(sources)),
        wall_s=wall,
        band_deg=float(first.metrics.get("settling_band_deg", 2.5)),
        control_start=first.control_start,
        notes=list(inputs.notes),
    )
    failed = [r for r in runs.values() if r.error is not None]
    if failed:
        settings.notes.append(
            "Failed runs (metrics cover the time simulated before the failure): "
            + "; ".join(f"{r.name} at t = {r.sim_s:.3f} s: {r.error}" for r in failed)
        )
    try:
        metrics, claims = write_report(out, runs, settings)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write the report ({exc})") from None
    if failed:
        r = failed[0]
        raise UserError(
            f"{len(failed)} scenario(s) failed, first {r.name} at t = {r.sim_s:.3f} s: "
            f"{r.error} (report written to {out})"
        )
    return metrics, claims, runs


def main(args: argparse.Namespace) -> int:
    """Run ``capsule-cosim reproduce``; print the summary; 0 when everything was written."""
    stop = parse_stop_time(args.stop_time)
    metrics, claims, _ = reproduce(
        args.out,
        backend=args.backend,
        jobs=args.jobs,
        stop_time=stop,
        regenerate=args.regenerate_sources,
    )
    print(summary_text(metrics, claims))
    print(f"\nreport: {args.out / 'index.html'} (also README.md, metrics.json, claims.json)")
    return 0
