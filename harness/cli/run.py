"""``capsule-cosim run SCENARIO``: run a scenario, write results.csv, metrics.json, trajectory.png.

SCENARIO is a ``.ssp`` path, a scenario source folder, or a scenario name
(``ssp_scenarios/<name>.ssp``; with ``--backend inprocess`` the source folder
``ssp_scenarios/<name>/`` also works without FMUs).
"""

from __future__ import annotations

import argparse
import sys
from fractions import Fraction
from pathlib import Path

from capsule_cosim.harness.master import EXCHANGES, TimeError, UserError, to_fraction
from capsule_cosim.harness.run.assemble import BACKENDS
from capsule_cosim.harness.run.progress import time_progress
from capsule_cosim.harness.run.session import record_run
from capsule_cosim.harness.scenarios.resolve import resolve


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim run``."""
    parser.add_argument("scenario", help="a .ssp path, a scenario folder or a scenario name")
    parser.add_argument("--backend", choices=BACKENDS, default="fmu", help="slave backend")
    parser.add_argument("--stop-time", type=str, default=None, help="stop time, s")
    parser.add_argument(
        "--exchange",
        choices=EXCHANGES,
        default="gauss-seidel",
        help="data-exchange order (jacobi: as libcosim and FMPy's SSP simulator)",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="output folder (default results/<name>)"
    )
    parser.add_argument("--no-plot", action="store_true", help="skip trajectory.png")


def main(args: argparse.Namespace) -> int:
    """Run, write the three outputs, print a summary line; nonzero exit on failure."""
    stop: Fraction | None = None
    if args.stop_time is not None:
        try:
            stop = to_fraction(args.stop_time)
        except TimeError as exc:
            raise UserError(f"--stop-time {args.stop_time}: {exc}") from None
    path = resolve(args.scenario, args.backend)
    progress = None
    if sys.stderr.isatty():
        progress = time_progress(float(stop) if stop is not None else None)
    run = record_run(
        path,
        args.backend,
        args.out,
        stop,
        plot=not args.no_plot,
        progress=progress,
        exchange=args.exchange,
    )
    result, metrics = run.result, run.metrics
    if result.error is not None:
        print(
            f"capsule-cosim run: error: {result.error} (results up to t = {result.sim_s:.3f} s "
            f"written to {run.out})",
            file=sys.stderr,
        )
        return 1
    ts = metrics.get("settling_time_s")
    settle = "not settled" if ts is None else f"settles in {ts:.2f} s"
    print(
        f"{run.name}: {settle}, overshoot {metrics['overshoot_deg']:.1f} deg, "
        f"{result.sim_s:.1f} s simulated in {result.wall_s:.2f} s "
        f"({result.real_time_factor:.1f}x real time); results in {run.out}"
    )
    return 0
