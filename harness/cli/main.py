"""``capsule-cosim`` command line: one subcommand per module, imported only when used.

Each subcommand module exposes ``add_arguments(parser)`` and ``main(args) -> int``.
Errors that a user can fix (:class:`capsule_cosim.harness.master.errors.UserError`, an
unusable path) print one line and exit with status 2; a peer that cannot be reached or a
full disk print one line and exit 1. Nothing prints a traceback for bad input.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from typing import NoReturn

# The models use tiny matrices: one BLAS thread (a thread pool oversubscribes the cores
# and made a 5x5 expm 100x slower). Set before any subcommand imports numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

USER_PATH_ERRORS = (
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    IsADirectoryError,
    PermissionError,
)
"""Errors of a path given on the command line (exit 2, as bad input); any other OSError
(a full disk, say) exits 1."""

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "lut": ("capsule_cosim.harness.cli.lut", "generate or import magnetic actuation lookup tables"),
    "build": (
        "capsule_cosim.harness.cli.build",
        "build every FMU and pack the SSP scenarios (a checkout's fmus/ and "
        "ssp_scenarios/, the user cache when installed)",
    ),
    "run": ("capsule_cosim.harness.cli.run", "run one scenario (.ssp path or scenario name)"),
    "swap": (
        "capsule_cosim.harness.cli.swap",
        "put another FMU into a scenario's slot (checks the slot's contract)",
    ),
    "check-slot": (
        "capsule_cosim.harness.cli.check_slot",
        "check that an FMU fits a scenario slot (variables, causality, type, unit, counters)",
    ),
    "reproduce": (
        "capsule_cosim.harness.cli.reproduce",
        "run the paper's eight scenarios and write the report",
    ),
    "analyze": ("capsule_cosim.harness.cli.analyze", "linear analysis of every operating point"),
    "bench": (
        "capsule_cosim.harness.cli.bench",
        "benchmarks: MPC step, co-simulation speed, peers",
    ),
    "sweep": (
        "capsule_cosim.harness.cli.sweep",
        "design-space sweeps and Monte-Carlo runs on Dask (a TOML spec)",
    ),
    "robustness": (
        "capsule_cosim.harness.cli.robustness",
        "robustness sweeps of the closed loop: exchange, sub-step, delays, rates, seeds, "
        "targets, torque-map error, feedback strength and bandwidth",
    ),
    "peer": (
        "capsule_cosim.harness.cli.peer",
        "stand in for the other PC of the TCP/IP link (LabVIEW side or simulated capsule)",
    ),
}


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose refusal is one line, as every other refusal is."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE`` (and where the usage is) and exit with status 2."""
        self.exit(2, f"{self.prog}: error: {message} (usage: {self.prog} --help)\n")


def build_parser(selected: str | None) -> argparse.ArgumentParser:
    """Parser with every subcommand listed; only ``selected`` gets its arguments."""
    parser = OneLineParser(prog="capsule-cosim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            importlib.import_module(module).add_arguments(p)
    return parser


def _run(argv: list[str], selected: str | None, prog: str) -> int:
    """Parse ``argv`` and run its subcommand; a user's error is one line and a status."""
    # Imported here, inside main's handler, so that Ctrl-C while the libraries load is
    # an interruption like any other.
    from capsule_cosim.components.link import LinkError
    from capsule_cosim.harness.master import UserError

    parser = build_parser(selected if selected in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    module = importlib.import_module(SUBCOMMANDS[args.command][0])
    try:
        return int(module.main(args) or 0)
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except LinkError as exc:  # the other PC is not there, or left
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # a path the user named is unusable, or the disk is full
        from capsule_cosim.harness.workspace import build_output_hint

        where = f"{exc.filename}: " if exc.filename is not None else ""
        hint = build_output_hint(exc.filename)
        print(f"{prog}: error: {where}{exc.strerror or exc}{hint}", file=sys.stderr)
        return 2 if isinstance(exc, USER_PATH_ERRORS) else 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script (``argv`` None: the process's own arguments)."""
    as_script = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in argv if not a.startswith("-")), None)
    prog = f"capsule-cosim {selected}" if selected in SUBCOMMANDS else "capsule-cosim"
    try:
        code = _run(argv, selected, prog)
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM where a command asked for it
        detail = getattr(exc, "detail", "")
        print(f"{prog}: interrupted" + (f"; {detail}" if detail else ""), file=sys.stderr)
        code = 128 + int(getattr(exc, "signum", signal.SIGINT))
    slaves = sys.modules.get("capsule_cosim.harness.master.fmu_slave")
    if as_script and slaves is not None and getattr(slaves, "PYTHONFMU_LOADED", False):
        # Every FMU is freed by now and every file closed; skip the interpreter's
        # teardown, where pythonfmu's runtime sometimes aborts.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
