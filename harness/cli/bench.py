"""``capsule-cosim bench``: MPC step time, co-simulation speed and master overhead, with peers.

Writes ``OUT/bench.json`` and ``OUT/bench.md`` (see
:mod:`capsule_cosim.harness.bench.suite`) and prints the Markdown.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from capsule_cosim.harness.bench.report import markdown
from capsule_cosim.harness.bench.suite import (
    DEFAULT_SCENARIO,
    FULL_REPS,
    FULL_STOP_S,
    QUICK_STOP_S,
    BenchConfig,
    run_bench,
)
from capsule_cosim.harness.cli.paths import path_arg, scenario_arg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim bench``."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"1 repetition and a {QUICK_STOP_S:g} s stop time (a smoke run, not figures)",
    )
    parser.add_argument(
        "--out", type=path_arg, default=Path("bench"), help="output folder (default %(default)s/)"
    )
    parser.add_argument(
        "--scenario",
        type=scenario_arg,
        default=DEFAULT_SCENARIO,
        help=f"scenario name or .ssp path (default {DEFAULT_SCENARIO})",
    )
    parser.add_argument(
        "--reps", type=int, default=None, help=f"repetitions (default {FULL_REPS}; 1 quick)"
    )
    parser.add_argument(
        "--stop-time",
        type=float,
        default=None,
        help=f"co-simulation stop time, s (default {FULL_STOP_S:g})",
    )
    parser.add_argument(
        "--yes",
        action="store_true",
        help="run even if one run of the scenario is projected over 1 h of wall time",
    )
    parser.add_argument("--no-peers", action="store_true", help="skip libcosim and fmpy.ssp")
    parser.add_argument(
        "--no-sweep", action="store_true", help="skip the sweep-scaling measurement on Dask"
    )
    parser.add_argument(
        "--no-native", action="store_true", help="skip native physics against Python"
    )
    parser.add_argument(
        "--profile",
        action="store_true",
        help="also profile the FMU-backend run (cProfile) into OUT/profile_fmu.txt",
    )


def main(args: argparse.Namespace) -> int:
    """Run the benchmark and print its Markdown report."""
    config = BenchConfig(
        out=args.out,
        scenario=args.scenario,
        quick=args.quick,
        reps=args.reps,
        stop_time=args.stop_time,
        peers=not args.no_peers,
        profile=args.profile,
        sweep=not args.no_sweep,
        native=not args.no_native,
        confirmed=args.yes,
    )
    print(markdown(run_bench(config)))
    return 0
