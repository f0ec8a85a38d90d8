"""``capsule-cosim run SCENARIO``: run a scenario, write results.csv, metrics.json, trajectory.png.

SCENARIO is a ``.ssp`` path, a scenario source folder, or a scenario name
(``ssp_scenarios/<name>.ssp``; with ``--backend inprocess`` the source folder
``ssp_scenarios/<name>/`` also works without FMUs).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

from harness.errors import UserError
from harness.runner import BACKENDS, run_loaded
from harness.ssp import LoadedScenario, load_scenario
from harness.timebase import TimeError, to_fraction


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim run``."""
    parser.add_argument("scenario", help="a .ssp path, a scenario folder or a scenario name")
    parser.add_argument("--backend", choices=BACKENDS, default="fmu", help="slave backend")
    parser.add_argument("--stop-time", type=str, default=None, help="stop time, s")
    parser.add_argument(
        "--out", type=Path, default=None, help="output folder (default results/<name>)"
    )
    parser.add_argument("--no-plot", action="store_true", help="skip trajectory.png")


def resolve(scenario: str, backend: str) -> Path:
    """The archive or folder a SCENARIO argument names."""
    from harness.scenarios import SCENARIO_DIR

    p = Path(scenario)
    if p.exists():
        return p
    if "/" in scenario or scenario.endswith(".ssp"):
        raise UserError(f"file {scenario}: no such scenario archive or folder")
    archive = SCENARIO_DIR / f"{scenario}.ssp"
    if archive.is_file():
        return archive
    folder = SCENARIO_DIR / scenario
    if folder.is_dir():
        if backend == "inprocess":
            return folder
        raise UserError(
            f"file {archive}: missing; run `capsule-cosim build` first (or use --backend inprocess)"
        )
    names = (
        sorted(d.name for d in SCENARIO_DIR.iterdir() if d.is_dir())
        if SCENARIO_DIR.is_dir()
        else []
    )
    raise UserError(f"unknown scenario {scenario!r}; known: {', '.join(names) or 'none'}")


def _progress_bar(stop: float) -> Callable[[float], None]:
    def show(t: float) -> None:
        frac = min(1.0, t / stop) if stop > 0 else 1.0
        n = int(frac * 30)
        sys.stderr.write(f"\r[{'#' * n}{'.' * (30 - n)}] {100 * frac:5.1f}%  t = {t:7.3f} s")
        if frac >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def controller_settings(loaded: LoadedScenario) -> tuple[float, float]:
    """(target rad, control start s) from the controller's start values."""
    s = loaded.scenario
    try:
        ctl = s.component("controller")
    except KeyError:
        return math.radians(30.0), 0.0
    ref = ctl.parameter("theta_ref")
    start = ctl.parameter("control_start_s")
    return (
        float(ref) if ref is not None else math.radians(30.0),  # type: ignore[arg-type]
        float(start) if start is not None else 0.0,  # type: ignore[arg-type]
    )


def main(args: argparse.Namespace) -> int:
    """Run, write the three outputs, print a summary line; nonzero exit on failure."""
    from harness.metrics import compute_metrics

    path = resolve(args.scenario, args.backend)
    loaded = load_scenario(path, backend=args.backend)
    try:
        stop: Fraction | None = None
        if args.stop_time is not None:
            try:
                stop = to_fraction(args.stop_time)
            except TimeError as exc:
                raise UserError(f"--stop-time {args.stop_time}: {exc}") from None
        name = loaded.scenario.name
        out = args.out or Path("results") / name
        out.mkdir(parents=True, exist_ok=True)
        stop_f = float(stop if stop is not None else loaded.scenario.stop_time)
        progress = _progress_bar(stop_f) if sys.stderr.isatty() else None
        result = run_loaded(
            loaded,
            args.backend,
            stop_time=stop,
            progress=progress,
            csv_path=out / "results.csv",  # type: ignore[arg-type]
        )
        ref, t0 = controller_settings(loaded)
        metrics = compute_metrics(result.data, ref, t0) if result.data["time"].size else {}
        metrics.update(
            scenario=name,
            backend=args.backend,
            wall_time_s=result.wall_s,
            real_time_factor=result.real_time_factor,
            completed=result.error is None,
            error=None if result.error is None else str(result.error),
        )
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        if not args.no_plot and result.data["time"].size:
            from harness.plotting import plot_trajectory

            plot_trajectory(result.data, out / "trajectory.png", f"{name} ({args.backend})", ref)
        if result.error is not None:
            print(
                f"capsule-cosim run: error: {result.error} (results up to t = {result.sim_s:.3f} s "
                f"written to {out})",
                file=sys.stderr,
            )
            return 1
        ts = metrics.get("settling_time_s")
        settle = "not settled" if ts is None else f"settles in {ts:.2f} s"
        print(
            f"{name}: {settle}, overshoot {metrics['overshoot_deg']:.1f} deg, "
            f"{result.sim_s:.1f} s simulated in {result.wall_s:.2f} s "
            f"({result.real_time_factor:.1f}x real time); results in {out}"
        )
        return 0
    finally:
        loaded.cleanup()
