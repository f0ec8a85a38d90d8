"""Figures of a sweep's results (matplotlib, Agg): heatmaps, histograms over seeds, the
simulated stability map beside the lifted one.

* ``heatmap_settling_time.png`` and ``heatmap_settled_fraction.png``: over two axes
  (``[figures] heatmap`` of the spec, or its first two numeric one-parameter axes), one
  panel per combination of the other axes; each pixel aggregates the seeds (median
  settling time of the settled runs, fraction of runs settled). Failed runs are left
  out and a pixel with no successful run is crossed.
* ``hist_seeds.png``: the settling times over the seeds, one panel per combination of
  the other axes (when there are at most :data:`MAX_PANELS`); without seeds, over the
  samples of the last axis of numbered joint values (``hist_<axis>.png``), e.g. a
  Monte-Carlo over tolerances.
* ``stability_compare.png`` and ``stability_compare.csv``: for a sweep over
  ``controller.rate_hz`` x ``camera.hold_rate_hz`` of paper scenarios, the lifted
  loop's verdict from ``capsule-cosim analyze``'s ``stability_map.csv`` beside the
  simulated settled fraction, a mismatch (stable but settled in under half the runs, or
  unstable but settled in at least half) outlined. Panels whose cells change any other
  parameter than the rates and the seeds are not compared: the lifted map is of the
  paper configuration.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
from matplotlib.patches import Rectangle

from capsule_cosim.components.closed_loop import paper_config
from capsule_cosim.components.parameters import EkfParams
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, parse_name
from capsule_cosim.harness.sweep.spec import SCENARIO, SEED_AXIS, Axis, SweepSpec

MAX_PANELS = 16
"""Most panels drawn in one figure (further combinations are left out, and said so)."""
MPC_RATE, CAMERA_RATE = "controller.rate_hz", "camera.hold_rate_hz"
"""The targets of the stability map's axes."""

Row = Mapping[str, Any]


def _column(axis: Axis) -> str:
    """The table column that holds an axis's position: its label, or its one target."""
    return axis.name if axis.labelled else axis.targets[0]


def heatmap_axes(spec: SweepSpec) -> tuple[str, str] | None:
    """Targets on x and y of the heatmaps: the spec's choice, or its first two numeric axes."""
    if spec.heatmap is not None:
        return spec.heatmap
    numeric = [
        a.targets[0]
        for a in spec.axes
        if not a.labelled
        and a.name != SCENARIO
        and len(a.points) > 1
        and all(isinstance(p.label, int | float) for p in a.points)
    ]
    return (numeric[0], numeric[1]) if len(numeric) >= 2 else None


def facets(spec: SweepSpec, rows: Sequence[Row], skip: Sequence[str]) -> dict[str, list[Row]]:
    """Rows grouped by the axes other than ``skip`` and the seeds (key: a readable label)."""
    others = [
        a for a in spec.axes if a.name != SEED_AXIS and _column(a) not in skip and len(a.points) > 1
    ]
    groups: dict[str, list[Row]] = {}
    for r in rows:
        label = ", ".join(f"{_column(a)}={r.get(_column(a))}" for a in others) or "all"
        groups.setdefault(label, []).append(r)
    return groups


def _settled(r: Row) -> bool:
    return bool(r.get("settled")) if "settled" in r else r.get("settling_time_s") is not None


def _grid(rows: Sequence[Row], x: str, y: str) -> tuple[list[float], list[float], dict]:
    xs = sorted({r[x] for r in rows if r.get(x) is not None})
    ys = sorted({r[y] for r in rows if r.get(y) is not None})
    cells: dict[tuple[int, int], list[Row]] = {}
    for r in rows:
        if r.get(x) is not None and r.get(y) is not None:
            cells.setdefault((ys.index(r[y]), xs.index(r[x])), []).append(r)
    return xs, ys, cells


def aggregate(runs: Sequence[Row]) -> tuple[float, float]:
    """(settled fraction, median settling time of the settled runs in s) of successful runs."""
    ok = [r for r in runs if r.get("status") == "ok"]
    if not ok:
        return math.nan, math.nan
    times = [
        r["settling_time_s"] for r in ok if _settled(r) and r.get("settling_time_s") is not None
    ]
    frac = sum(_settled(r) for r in ok) / len(ok)
    return frac, float(np.median(times)) if times else math.nan


def _panels(n: int) -> tuple[Any, Any]:
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.9 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes.flat


def _limited(groups: dict[str, list[Row]], log: Callable[[str], None], what: str) -> list:
    items = list(groups.items())
    if len(items) > MAX_PANELS:
        log(f"{what}: {len(items)} panels, drawing the first {MAX_PANELS}")
    return items[:MAX_PANELS]


def plot_heatmaps(
    spec: SweepSpec, rows: Sequence[Row], out: Path, log: Callable[[str], None]
) -> list[Path]:
    """``heatmap_settling_time.png`` and ``heatmap_settled_fraction.png`` (none without two axes)."""
    pair = heatmap_axes(spec)
    if pair is None or not ({"settled", "settling_time_s"} & set(spec.metrics)):
        return []
    x, y = pair
    groups = _limited(facets(spec, rows, pair), log, "heatmaps")
    written = []
    for kind, title, cmap, vmax in (
        ("settling_time", "median settling time (s)", "viridis_r", None),
        ("settled_fraction", "fraction of runs settled", "RdYlGn", 1.0),
    ):
        fig, axes = _panels(len(groups))
        for ax, (label, sub) in zip(axes, groups, strict=False):
            xs, ys, cells = _grid(sub, x, y)
            Z = np.full((len(ys), len(xs)), np.nan)
            empty = []
            for (i, j), runs in cells.items():
                frac, ts = aggregate(runs)
                Z[i, j] = ts if kind == "settling_time" else frac
                if math.isnan(frac):
                    empty.append((i, j))
            cm = plt.get_cmap(cmap).with_extremes(bad="0.8")
            im = ax.imshow(Z, origin="lower", cmap=cm, vmin=0.0, vmax=vmax, aspect="auto")
            for i in range(len(ys)):
                for j in range(len(xs)):
                    if (i, j) in empty:
                        ax.text(j, i, "x", ha="center", va="center", fontsize=9)
                    elif not math.isnan(Z[i, j]):
                        ax.text(j, i, f"{Z[i, j]:.2g}", ha="center", va="center", fontsize=7)
                    elif kind == "settling_time":
                        ax.text(j, i, "n.s.", ha="center", va="center", fontsize=6)
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], fontsize=7)
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
            ax.set_xlabel(x)
            ax.set_ylabel(y)
            ax.set_title(label, fontsize=8)
            fig.colorbar(im, ax=ax, label=title)
        note = "n.s.: none settled; x: every run failed" if kind == "settling_time" else ""
        fig.suptitle(f"{spec.path.name}: {title}\n{note}".strip(), fontsize=9)
        fig.tight_layout()
        path = out / f"heatmap_{kind}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def sample_axis(spec: SweepSpec) -> Axis | None:
    """The axis the histograms run over: the seeds, else the last axis of numbered samples."""
    seeds = spec.seeds
    if seeds is not None and len(seeds.points) > 1:
        return seeds
    numbered = [
        a
        for a in spec.axes
        if a.labelled and len(a.points) > 1 and all(isinstance(p.label, int) for p in a.points)
    ]
    return numbered[-1] if numbered else None


def plot_histograms(
    spec: SweepSpec, rows: Sequence[Row], out: Path, log: Callable[[str], None]
) -> list[Path]:
    """``hist_<axis>.png``: settling time over the seeds (or samples), a panel per other case."""
    axis = sample_axis(spec)
    if axis is None or "settling_time_s" not in spec.metrics:
        return []
    groups = facets(spec, rows, (axis.name,))
    what = "seeds" if axis.name == SEED_AXIS else f"{axis.name} samples"
    if len(groups) > MAX_PANELS:
        log(f"histograms over {what}: {len(groups)} combinations, more than {MAX_PANELS}; skipped")
        return []
    fig, axes = _panels(len(groups))
    for ax, (label, sub) in zip(axes, groups.items(), strict=False):
        ok = [r for r in sub if r.get("status") == "ok"]
        times = [r["settling_time_s"] for r in ok if r.get("settling_time_s") is not None]
        if times:
            ax.hist(times, bins=min(20, max(5, len(times) // 2)), color="tab:blue", alpha=0.8)
        else:
            ax.text(0.5, 0.5, "none settled", transform=ax.transAxes, ha="center")
        ax.set_xlabel("settling time (s)")
        ax.set_ylabel("runs")
        ax.set_title(label, fontsize=8)
        ax.text(
            0.98,
            0.95,
            f"{len(times)}/{len(sub)} settled\n{len(sub) - len(ok)} failed",
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=8,
        )
    fig.suptitle(f"{spec.path.name}: settling time over {len(axis.points)} {what}", fontsize=9)
    fig.tight_layout()
    path = out / f"hist_{'seeds' if axis.name == SEED_AXIS else axis.name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def estimator_of(scenario: str) -> str | None:
    """'ekf' or 'camera_only' for a paper scenario's estimator (None for other scenarios)."""
    if scenario not in SCENARIO_NAMES:
        return None
    cfg = paper_config(*parse_name(scenario))
    return "ekf" if isinstance(cfg.estimator, EkfParams) else "camera_only"


def read_stability_map(path: Path) -> list[dict[str, Any]]:
    """Rows of ``capsule-cosim analyze``'s ``stability_map.csv``.

    Raises
    ------
    UserError
        The file does not read or lacks a column of the map.
    """
    try:
        rows = pacsv.read_csv(path).to_pylist()
    except (OSError, pa.ArrowInvalid) as exc:
        raise UserError(f"file {path}: not a readable stability map: {exc}") from None
    need = {"mpc_rate_hz", "camera_rate_hz", "estimator", "spectral_radius", "stable"}
    if not rows or need - set(rows[0]):
        raise UserError(f"file {path}: a stability map needs the columns {', '.join(sorted(need))}")
    return rows


def _lifted(table: Sequence[Row], estimator: str, fm: float, fc: float) -> Row | None:
    return next(
        (
            r
            for r in table
            if r["estimator"] == estimator
            and math.isclose(float(r["mpc_rate_hz"]), fm)
            and math.isclose(float(r["camera_rate_hz"]), fc)
        ),
        None,
    )


def compare_stability(
    spec: SweepSpec, rows: Sequence[Row], table: Sequence[Row]
) -> dict[str, list[dict[str, Any]]]:
    """Per panel, the map's verdict and the simulation's outcome at each (MPC, camera) rate.

    Returns
    -------
    dict
        Panel label -> rows (estimator, rates, spectral radius, ``lifted_stable``,
        ``settled_fraction``, ``median_settling_time_s``, ``agree``); empty when the
        sweep has no ``controller.rate_hz`` x ``camera.hold_rate_hz`` axes.
    """
    one = {a.targets[0] for a in spec.axes if not a.labelled}
    if not {MPC_RATE, CAMERA_RATE} <= one:
        return {}
    seeds = set(spec.seeds.targets) if spec.seeds else set()
    free = {MPC_RATE, CAMERA_RATE, *seeds, "cell", SCENARIO}
    set_by_cells = {t for a in spec.axes for t in a.targets} - free
    out: dict[str, list[dict[str, Any]]] = {}
    for label, sub in facets(spec, rows, (MPC_RATE, CAMERA_RATE)).items():
        if any(r.get(t) is not None for r in sub for t in set_by_cells):
            continue
        estimator = estimator_of(str(sub[0][SCENARIO]))
        if estimator is None:
            continue
        xs, ys, cells = _grid(sub, CAMERA_RATE, MPC_RATE)
        panel = []
        for (i, j), runs in sorted(cells.items()):
            ref = _lifted(table, estimator, ys[i], xs[j])
            if ref is None:
                continue
            frac, ts = aggregate(runs)
            stable = bool(ref["stable"])
            panel.append(
                {
                    "panel": label,
                    "estimator": estimator,
                    "mpc_rate_hz": ys[i],
                    "camera_rate_hz": xs[j],
                    "spectral_radius": float(ref["spectral_radius"]),
                    "lifted_stable": stable,
                    "settled_fraction": frac,
                    "median_settling_time_s": ts,
                    "agree": None if math.isnan(frac) else stable == (frac >= 0.5),
                }
            )
        if panel:
            out[label] = panel
    return out


def plot_stability_comparison(
    spec: SweepSpec, rows: Sequence[Row], map_csv: Path, out: Path, log: Callable[[str], None]
) -> list[Path]:
    """``stability_compare.png`` and ``.csv`` (none when nothing is comparable)."""
    compared = compare_stability(spec, rows, read_stability_map(map_csv))
    if not compared:
        log(
            f"stability map: nothing to compare (needs paper scenarios swept over "
            f"{MPC_RATE} x {CAMERA_RATE} at rates of {map_csv})"
        )
        return []
    flat = [r for panel in compared.values() for r in panel]
    csv_path = out / "stability_compare.csv"
    pacsv.write_csv(pa.Table.from_pylist(flat), csv_path)
    items = list(compared.items())[: MAX_PANELS // 2]
    fig, axes = plt.subplots(len(items), 2, figsize=(10, 4.2 * len(items)), squeeze=False)
    for row_axes, (label, panel) in zip(axes, items, strict=False):
        xs = sorted({r["camera_rate_hz"] for r in panel})
        ys = sorted({r["mpc_rate_hz"] for r in panel})
        lifted = np.full((len(ys), len(xs)), np.nan)
        settled = np.full((len(ys), len(xs)), np.nan)
        for r in panel:
            i, j = ys.index(r["mpc_rate_hz"]), xs.index(r["camera_rate_hz"])
            lifted[i, j] = 1.0 if r["lifted_stable"] else 0.0
            settled[i, j] = r["settled_fraction"]
        for ax, Z, title in (
            (
                row_axes[0],
                lifted,
                f"lifted loop ({panel[0]['estimator']}): green stable, red unstable; rho per T_s",
            ),
            (row_axes[1], settled, "simulation: fraction of runs settled"),
        ):
            ax.imshow(Z, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
            for r in panel:
                i, j = ys.index(r["mpc_rate_hz"]), xs.index(r["camera_rate_hz"])
                text = f"{r['spectral_radius']:.3f}" if Z is lifted else f"{Z[i, j]:.2g}"
                ax.text(j, i, text, ha="center", va="center", fontsize=6)
                if r["agree"] is False:
                    ax.add_patch(
                        Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="magenta", lw=2.5)
                    )
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], fontsize=7)
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
            ax.set_xlabel("camera hold rate (Hz)")
            ax.set_ylabel("MPC rate (Hz)")
            ax.set_title(f"{label}\n{title}", fontsize=8)
    mismatches = sum(r["agree"] is False for r in flat)
    fig.suptitle(
        f"{spec.path.name}: lifted verdict vs simulation, {mismatches} mismatch(es) outlined",
        fontsize=9,
    )
    fig.tight_layout()
    png = out / "stability_compare.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return [png, csv_path]


def write_figures(
    spec: SweepSpec,
    rows: Sequence[Row],
    out: Path,
    stability_map: Path | None = None,
    log: Callable[[str], None] = lambda _: None,
) -> list[Path]:
    """Every figure the sweep's axes allow, written into ``out``; the paths written.

    Parameters
    ----------
    spec : SweepSpec
        The sweep (its axes decide the figures).
    rows : sequence of mapping
        The results table's rows (:func:`capsule_cosim.harness.sweep.table.read_results`).
    out : Path
        Folder to write into.
    stability_map : Path, optional
        ``stability_map.csv`` of ``capsule-cosim analyze`` to compare with.
    log : callable
        Receives a line for each figure left out and why.
    """
    written = plot_heatmaps(spec, rows, out, log) + plot_histograms(spec, rows, out, log)
    if stability_map is not None:
        written += plot_stability_comparison(spec, rows, stability_map, out, log)
    return written
