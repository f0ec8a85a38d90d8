"""``capsule-cosim sweep SPEC.toml --out DIR``: a design-space sweep or Monte-Carlo on Dask.

Checks the options, the spec and every cell's values and stop time first, then runs
every cell of the spec not yet in DIR (on a local cluster of worker processes, or on
the cluster at ``--scheduler``), writes ``results.parquet`` and ``results.csv`` as the
cells complete, then the figures. See ``docs/sweeps.md``.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from pathlib import Path

from capsule_cosim.harness.cli.paths import path_arg
from capsule_cosim.harness.link import parse_address
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.run.control import interruptible
from capsule_cosim.harness.sweep import load_spec, read_results, run_sweep
from capsule_cosim.harness.sweep.figures import read_stability_map, write_figures
from capsule_cosim.harness.sweep.runner import check_cluster
from capsule_cosim.harness.sweep.table import CSV, TABLE


def _log(line: str) -> None:
    print(line, file=sys.stderr)


def _check_out(out: Path) -> None:
    """Refuse an output folder that cannot be made, without making it.

    :func:`~capsule_cosim.harness.sweep.run_sweep` makes the folder only once the cells
    are checked, so that a bad spec leaves nothing behind; a folder that could never be
    made is refused here, before the scenarios are loaded.
    """
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is a file, not a folder")
    parent = next(p for p in out.absolute().parents if p.exists())
    if not out.exists() and not parent.is_dir():
        raise UserError(f"--out {out}: cannot write there ({os.strerror(errno.ENOTDIR)})")
    if not os.access(out if out.exists() else parent, os.W_OK | os.X_OK):
        raise UserError(f"--out {out}: cannot write there ({os.strerror(errno.EACCES)})")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim sweep``."""
    parser.add_argument("spec", type=path_arg, help="the sweep specification (.toml)")
    parser.add_argument("--out", type=path_arg, required=True, help="output folder (resumable)")
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://host:8786 (default: a local cluster)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes of the local cluster (default: the cores)",
    )
    parser.add_argument(
        "--dashboard-address",
        default=":8787",
        help="where the local cluster serves its dashboard (default :8787)",
    )
    parser.add_argument(
        "--retry-failed", action="store_true", help="run the cells recorded as failed again"
    )
    parser.add_argument(
        "--stability-map",
        type=path_arg,
        default=None,
        metavar="CSV",
        help="stability_map.csv of capsule-cosim analyze, drawn beside the simulated map",
    )
    parser.add_argument("--no-figures", action="store_true", help="write the table only")
    parser.add_argument(
        "--yes",
        action="store_true",
        help="run even if a cell's projected wall time exceeds 1 h",
    )


def main(args: argparse.Namespace) -> int:
    """Run the sweep, draw the figures, print a summary; 1 if a cell failed."""
    parse_address(args.dashboard_address, "--dashboard-address", host_required=False)
    check_cluster(args.scheduler, args.workers)
    if args.stability_map is not None:
        if not Path(args.stability_map).is_file():
            raise UserError(f"--stability-map {args.stability_map}: no such file")
        # read now, so that a bad map stops the command before the cells run
        read_stability_map(args.stability_map)
    _check_out(args.out)
    spec = load_spec(args.spec)
    # SIGTERM, like Ctrl-C, ends the sweep through its clean-up: the rows that arrived
    # are merged into the table before the command exits.
    with interruptible():
        outcome = run_sweep(
            spec,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=sys.stderr.isatty(),
            retry_failed=args.retry_failed,
            dashboard_address=args.dashboard_address,
            log=_log,
            confirmed=args.yes,
        )
    rows = read_results(args.out).to_pylist()
    figures = []
    if not args.no_figures:
        figures = write_figures(spec, rows, args.out, args.stability_map, _log)
    failed = [r for r in rows if r.get("status") == "failed"]
    if failed:
        first = failed[0]
        print(f"cell {first['cell']} failed: {first['error']}", file=sys.stderr)
    print(
        f"{spec.path.name}: {outcome.cells} cells ({outcome.ran} run, {outcome.skipped} "
        f"already done, {outcome.failed} failed) in {outcome.wall_s:.1f} s; "
        f"results in {args.out / TABLE} and {CSV}"
        + (f"; figures: {', '.join(p.name for p in figures)}" if figures else "")
    )
    return 1 if outcome.failed else 0
