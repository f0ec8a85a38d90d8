"""``capsule-cosim swap SCENARIO --slot SLOT --fmu MY.fmu --out NEW.ssp``.

Writes a new archive with the slot's component replaced by the FMU and an ``.ssv`` of
the FMU's parameters at their defaults
(:func:`capsule_cosim.harness.scenarios.swap.swap`), after checking the slot's
contract; a misfit stops with one line per mismatch and exit status 2. Run the result
with ``capsule-cosim run NEW.ssp``.
"""

from __future__ import annotations

import argparse

from capsule_cosim.harness.cli.paths import path_arg, scenario_arg
from capsule_cosim.harness.scenarios.slots import SLOTS
from capsule_cosim.harness.scenarios.swap import swap


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim swap``."""
    parser.add_argument(
        "scenario", type=scenario_arg, help="a .ssp archive or a paper scenario name"
    )
    parser.add_argument("--slot", required=True, choices=SLOTS, help="the slot to fill")
    parser.add_argument("--fmu", type=path_arg, required=True, help="the FMU to put in it")
    parser.add_argument("--out", type=path_arg, required=True, help="the new .ssp")
    parser.add_argument(
        "--step",
        default=None,
        help="communication step of the new component, s (default: the slot's present one)",
    )


def main(args: argparse.Namespace) -> int:
    """Swap, print what was written."""
    done = swap(args.scenario, args.slot, args.fmu, args.out, args.step)
    fit = done.fit
    print(
        f"{done.archive}: component {done.component} is now {fit.model} "
        f"({len(fit.parameters)} parameters at their defaults)"
    )
    for note in fit.notes:
        print(f"note: {note}")
    return 0
