"""``capsule-cosim check-slot FMU --slot NAME``: does an FMU fit a scenario slot?

The contract is the one :func:`capsule_cosim.harness.scenarios.slots.check_slot`
reads from the registry's components (docs/interface.md). A misfit stops with one
line per mismatch and exit status 2; a fit prints the variables checked, the
accepted deviations and the extra variables.
"""

from __future__ import annotations

import argparse

from capsule_cosim.harness.cli.paths import path_arg
from capsule_cosim.harness.scenarios.slots import SLOTS, check_slot


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim check-slot``."""
    parser.add_argument("fmu", type=path_arg, help="the .fmu to check")
    parser.add_argument("--slot", required=True, choices=SLOTS, help="the slot it should fill")


def main(args: argparse.Namespace) -> int:
    """Check, print the result; a misfit raises UserError (exit status 2)."""
    fit = check_slot(args.fmu, args.slot).require()
    extra = f"; extra: {', '.join(fit.extra)}" if fit.extra else ""
    print(
        f"{fit.fmu} ({fit.model}) fits slot {fit.slot}: {len(fit.checked)} variables checked{extra}"
    )
    for note in fit.notes:
        print(f"note: {note}")
    return 0
