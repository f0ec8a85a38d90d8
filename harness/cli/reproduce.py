"""``capsule-cosim reproduce``: the paper's eight scenarios, figures, table and claims.

Builds what is missing or stale, runs the eight scenarios (``--native``: their
native-physics variants, reported under the paper's names) in parallel worker processes
and writes into the output folder (default ``report/``) ``index.html`` and
``README.md``, ``metrics.json``, ``claims.json``, ``timing.json`` and the PNG figures
(:mod:`capsule_cosim.harness.paper.reproduce`, :mod:`capsule_cosim.harness.paper.document`);
then prints the results table and one line per claim.

A failing claim is a finding, not an error: the exit status is 0 once everything is
written. A simulation that fails is an error (exit 2) after the report is written.
SIGTERM, like Ctrl-C, stops the workers and writes the report of the scenarios that
finished (the claims that need the others inconclusive), saying so in one line (exit
143 / 130).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli.paths import path_arg
from capsule_cosim.harness.master import EXCHANGES
from capsule_cosim.harness.paper.document import summary_text
from capsule_cosim.harness.paper.reproduce import parse_stop_time, reproduce
from capsule_cosim.harness.run.assemble import BACKENDS
from capsule_cosim.harness.run.control import interruptible


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim reproduce``."""
    parser.add_argument(
        "--out", type=path_arg, default=Path("report"), help="output folder (default report/)"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="worker processes (default: the number of cores; 1 runs in this process)",
    )
    parser.add_argument(
        "--backend", choices=BACKENDS, default="fmu", help="slave backend (default %(default)s)"
    )
    parser.add_argument(
        "--stop-time", type=str, default=None, help="stop time, s (default: the scenarios', 20 s)"
    )
    parser.add_argument(
        "--exchange",
        choices=EXCHANGES,
        default="gauss-seidel",
        help="data-exchange order (default %(default)s; jacobi: as libcosim and FMPy's SSP "
        "simulator)",
    )
    parser.add_argument(
        "--native",
        action="store_true",
        help="run the scenarios with native physics (C plant, drivers, IMU and camera)",
    )
    parser.add_argument(
        "--yes",
        action="store_true",
        help="run even if the eight runs are projected over an hour of wall time",
    )
    parser.add_argument(
        "--regenerate-sources",
        action="store_true",
        help="rewrite ssp_scenarios/<name>/ from components/parameters/ when they differ "
        "(default: run scenarios generated from the code, leaving the committed ones)",
    )


def main(args: argparse.Namespace) -> int:
    """Run ``capsule-cosim reproduce``; print the summary; 0 when everything was written."""
    if args.regenerate_sources:
        workspace.require_checkout("--regenerate-sources", "ssp_scenarios/")
    with interruptible():  # SIGTERM, like Ctrl-C, stops the workers and says so
        done = reproduce(
            args.out,
            backend=args.backend,
            jobs=args.jobs,
            stop_time=parse_stop_time(args.stop_time),
            regenerate=args.regenerate_sources,
            native=args.native,
            exchange=args.exchange,
            confirmed=args.yes,
        )
    print(summary_text(done.metrics, done.claims))
    print(f"\nreport: {args.out / 'index.html'} (also README.md, metrics.json, claims.json)")
    return 0
