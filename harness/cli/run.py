"""``capsule-cosim run SCENARIO``: run a scenario, write results.csv, metrics.json, trajectory.png.

SCENARIO is a ``.ssp`` path, a scenario source folder, or a scenario name
(``ssp_scenarios/<name>.ssp``; with ``--backend inprocess`` the source folder
``ssp_scenarios/<name>/`` also works without FMUs).

Exit status: 0 completed, 1 a component failed (a hung step included), 2 bad input or
a run projected over an hour without ``--yes``, 130 / 143 stopped by SIGINT / SIGTERM
(the results and metrics of what ran are written).
"""

from __future__ import annotations

import argparse
import math
import sys
from fractions import Fraction

from capsule_cosim.harness.cli.paths import path_arg, scenario_arg
from capsule_cosim.harness.master import (
    DEFAULT_STEP_TIMEOUT_S,
    EXCHANGES,
    TimeError,
    UserError,
    to_fraction,
)
from capsule_cosim.harness.run.assemble import BACKENDS
from capsule_cosim.harness.run.control import interruptible
from capsule_cosim.harness.run.session import record_run
from capsule_cosim.harness.scenarios.resolve import resolve


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim run``."""
    parser.add_argument(
        "scenario", type=scenario_arg, help="a .ssp path, a scenario folder or a scenario name"
    )
    parser.add_argument(
        "--backend", choices=BACKENDS, default="fmu", help="slave backend (default %(default)s)"
    )
    parser.add_argument(
        "--stop-time", type=str, default=None, help="stop time, s (default: the scenario's)"
    )
    parser.add_argument(
        "--exchange",
        choices=EXCHANGES,
        default="gauss-seidel",
        help="data-exchange order (default %(default)s; jacobi: as libcosim and FMPy's SSP "
        "simulator)",
    )
    parser.add_argument(
        "--out", type=path_arg, default=None, help="output folder (default results/<name>)"
    )
    parser.add_argument("--no-plot", action="store_true", help="skip trajectory.png")
    parser.add_argument(
        "--step-timeout",
        type=float,
        default=DEFAULT_STEP_TIMEOUT_S,
        metavar="S",
        help=(
            f"wall time one step of one component may take, s (default {DEFAULT_STEP_TIMEOUT_S:g})"
        ),
    )
    parser.add_argument(
        "--isolate",
        action="store_true",
        help="run each FMU in a child process (a crash or hang cannot take the run down)",
    )
    parser.add_argument(
        "--yes", action="store_true", help="run even if the projected wall time exceeds 1 h"
    )
    parser.add_argument("--realtime", action="store_true", help="pace the run to the wall clock")
    parser.add_argument(
        "--rt-factor",
        type=float,
        default=None,
        help="with --realtime: simulated seconds per wall-clock second (default 1)",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="COMPONENT.VARIABLE=VALUE",
        help="set a parameter for this run (checked like .ssv values); repeatable",
    )


def main(args: argparse.Namespace) -> int:
    """Run, write the three outputs, print a summary line; nonzero exit on failure."""
    with interruptible():
        return _main(args)


def _main(args: argparse.Namespace) -> int:
    stop: Fraction | None = None
    if args.stop_time is not None:
        try:
            stop = to_fraction(args.stop_time)
        except TimeError as exc:
            raise UserError(f"--stop-time {args.stop_time}: {exc}") from None
    if args.rt_factor is not None and not args.realtime:
        raise UserError("--rt-factor needs --realtime (without it the run is not paced)")
    rt_factor = 1.0 if args.rt_factor is None else args.rt_factor
    if not (math.isfinite(rt_factor) and rt_factor > 0):
        raise UserError(f"--rt-factor {rt_factor:g}: must be a positive number")
    timeout = args.step_timeout
    if not (math.isfinite(timeout) and timeout > 0):
        raise UserError(f"--step-timeout {timeout:g}: must be a positive number of seconds")
    path = resolve(args.scenario, args.backend)
    run = record_run(
        path,
        args.backend,
        args.out,
        stop,
        plot=not args.no_plot,
        exchange=args.exchange,
        show_progress=sys.stderr.isatty(),
        step_timeout=timeout,
        isolate=args.isolate,
        confirmed=args.yes,
        hard_stop=True,
        realtime=rt_factor if args.realtime else None,
        overrides=args.param,
    )
    result, metrics = run.result, run.metrics
    if result.stop is not None:
        what = result.stop.message
        if result.stop.reason == "signal":
            what = f"interrupted at t = {result.sim_s:.3f} s ({what})"
        print(
            f"capsule-cosim run: {what}; results up to there written to {run.out}",
            file=sys.stderr,
        )
        return result.stop.exit_code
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
        f"{result.simulated_s:.1f} s simulated in {result.wall_s:.2f} s "
        f"({result.real_time_factor:.1f}x real time); results in {run.out}"
    )
    return 0
