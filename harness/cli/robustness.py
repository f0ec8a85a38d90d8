"""``capsule-cosim robustness [--out DIR] [--only NAME ...] [--jobs N]``: the robustness sweeps.

Writes one CSV per sweep and ``summary.md`` with the verdict of every sweep whose
table is in the folder (:mod:`capsule_cosim.harness.robustness`); a table there that is
not its sweep's as this version writes it (another version's columns, no rows) is
refused in one line before any sweep runs. SIGTERM, like Ctrl-C, stops the workers and
keeps the tables of the sweeps that finished (exit 143 / 130).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from capsule_cosim.harness.cli.paths import path_arg
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.robustness.sweeps import SWEEPS, run_sweep
from capsule_cosim.harness.robustness.verdicts import VERDICTS, check_tables, write_summary
from capsule_cosim.harness.run.control import interruptible
from capsule_cosim.harness.workspace import prepare_out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim robustness``."""
    parser.add_argument(
        "--out",
        type=path_arg,
        default=Path("robustness"),
        help="output folder (default %(default)s/)",
    )
    parser.add_argument(
        "--only", nargs="+", default=None, choices=sorted(SWEEPS), help="sweeps to run"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes (default: the number of cores)",
    )


def main(args: argparse.Namespace) -> int:
    """Run the sweeps, write the tables and the summary, print the verdicts."""
    if args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: must be at least 1")
    prepare_out(args.out)  # before minutes of sweeps, not after them
    names = tuple(args.only or SWEEPS)
    check_tables(args.out, skip=names)  # the other tables the summary judges, likewise
    with interruptible():  # SIGTERM, like Ctrl-C, stops the workers and says so
        for i, name in enumerate(names):
            ok, text = VERDICTS[name](run_sweep(name, args.out, args.jobs))
            print(f"{name}: {'pass' if ok else 'FAIL'}: {text}", flush=True)
            # after each sweep: an interruption keeps what finished
            write_summary(args.out, pending=names[i + 1 :])
    return 0
