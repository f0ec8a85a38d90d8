"""``capsule-cosim lut``: generate the actuation table by FE, or import a Maxwell export.

``capsule-cosim lut generate [--coarse] --out TABLE.csv`` solves the 3-D magnetostatic
model (:mod:`components.magnetics.fe_model`, needs the ``fea`` extra: NGSolve).
``capsule-cosim lut import MAXWELL.csv --out TABLE.csv [--map SPEC]`` converts an ANSYS
Maxwell CSV export (:mod:`components.magnetics.maxwell`); the export must be UTF-8
text, comma-separated, and span the pitch range 0 to 90 deg.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from capsule_cosim.components.actuation import TableError
from capsule_cosim.components.geometry import CoilGeometry, MagnetGeometry
from capsule_cosim.components.magnetics.fe_model import PAPER_STEP_DEG
from capsule_cosim.harness.cli.paths import path_arg
from capsule_cosim.harness.master import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``generate`` and ``import`` sub-commands to ``parser``."""
    sub = parser.add_subparsers(dest="lut_command", metavar="ACTION", required=True)
    gen = sub.add_parser("generate", help="solve the FE model and write the table")
    gen.add_argument("--coarse", action="store_true", help="coarse mesh (about a minute)")
    gen.add_argument("--out", required=True, type=path_arg, help="output table CSV")
    gen.add_argument(
        "--step-deg",
        type=float,
        default=PAPER_STEP_DEG,
        help=f"pitch grid step over 0..90 deg (default {PAPER_STEP_DEG:g})",
    )
    gen.add_argument("--threads", type=int, default=None, help="solver threads")
    gen.add_argument(
        "--mu-r",
        type=float,
        default=None,
        help=f"core relative permeability (default {CoilGeometry.core_relative_permeability:g})",
    )
    gen.add_argument(
        "--remanence",
        type=float,
        default=None,
        help=f"magnet Br, T (default {MagnetGeometry.remanence:g})",
    )
    gen.add_argument(
        "--fine-h-mm", type=float, default=None, help="element size around the magnets, mm"
    )
    imp = sub.add_parser("import", help="convert an ANSYS Maxwell CSV export")
    imp.add_argument("maxwell_csv", type=path_arg, help="Maxwell CSV export")
    imp.add_argument("--out", required=True, type=path_arg, help="output table CSV")
    imp.add_argument(
        "--map",
        dest="mapping",
        default=None,
        help="COLUMN=TARGET,... with TARGET like coil1.magnet2.Fx, -coil1.magnet1.Ty or "
        "coils13.magnet1.Fz (default: columns named coilK_magnetJ_Fx/Fz/Ty)",
    )
    imp.add_argument("--angle-column", default=None, help="name of the pitch angle column")
    imp.add_argument(
        "--current",
        type=float,
        default=1.0,
        help="excitation current of the export, A (default %(default)g)",
    )


def _generate(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from capsule_cosim.components.geometry import CapsuleGeometry
    from capsule_cosim.components.magnetics import fe_model

    step = float(args.step_deg)
    if not (math.isfinite(step) and 0 < step <= 30):
        raise UserError(f"--step-deg must be in (0, 30], got {args.step_deg}")
    if args.threads is not None and args.threads < 1:
        raise UserError(f"--threads {args.threads}: must be at least 1")
    try:
        capsule = CapsuleGeometry()
        if args.remanence is not None:
            capsule = dataclasses.replace(
                capsule, magnet=MagnetGeometry(remanence=float(args.remanence))
            )
        coils = CoilGeometry()
        if args.mu_r is not None:
            coils = dataclasses.replace(coils, core_relative_permeability=float(args.mu_r))
    except ValueError as exc:
        raise UserError(str(exc)) from None
    settings = fe_model.COARSE if args.coarse else fe_model.FULL
    if args.fine_h_mm is not None:
        if not (math.isfinite(args.fine_h_mm) and 0.2 <= args.fine_h_mm <= 20):
            raise UserError(f"--fine-h-mm must be in [0.2, 20], got {args.fine_h_mm}")
        settings = dataclasses.replace(settings, fine_h=args.fine_h_mm * 1e-3)
    n = round(90.0 / step)
    if abs(n * step - 90.0) > 1e-9:
        raise UserError(f"--step-deg must divide 90, got {step}")
    grid = np.radians(np.linspace(0.0, 90.0, n + 1))
    try:
        result = fe_model.generate_table(
            capsule,
            coils,
            settings,
            grid,
            threads=args.threads,
            label="coarse" if args.coarse else "full",
        )
    except fe_model.SolverMissingError as exc:
        raise UserError(str(exc)) from None
    except fe_model.SolverFailedError as exc:  # the solve, not an input: exit status 1
        print(f"capsule-cosim lut: error: {exc}", file=sys.stderr)
        return 1
    _write(result.table, args.out)
    p = result.table.provenance
    print(
        f"wrote {args.out}: {p['dofs']} DOFs, {p['wall_time_s']} s, field angle at W "
        f"(all four) {p['field_at_W_all_four_deg']} deg"
    )
    return 0


def _write(table: object, out: Path) -> None:
    try:
        table.to_csv(out)  # type: ignore[attr-defined]
    except OSError as exc:
        raise UserError(f"{out}: cannot write table ({exc.strerror})") from None


def _import(args: argparse.Namespace) -> int:
    from capsule_cosim.components.magnetics.maxwell import import_maxwell_table

    try:
        table = import_maxwell_table(
            args.maxwell_csv, args.mapping, angle_column=args.angle_column, current=args.current
        )
    except TableError as exc:
        raise UserError(str(exc)) from None
    _write(table, args.out)
    print(f"wrote {args.out}: {table.theta_rad.shape[0]} angles from {args.maxwell_csv}")
    return 0


def main(args: argparse.Namespace) -> int:
    """Run ``lut generate`` or ``lut import``; bad input raises :class:`UserError`."""
    if args.lut_command == "generate":
        return _generate(args)
    return _import(args)
