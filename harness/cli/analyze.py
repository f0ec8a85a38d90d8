"""``capsule-cosim analyze [--out analysis/]``: linear analysis of every operating point.

Writes ``operating_points.csv``, ``stability_map.csv``, ``paper_cases.csv`` (with the
lifted margins and settling predictions unless ``--no-margins``), ``envelope.csv`` (with
the margins), ``pole_map.png``, ``bode_30deg.png``, ``stability_map.png`` and a
``README.md`` explaining them (see
:func:`capsule_cosim.harness.analysis.outputs.run_analysis`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from capsule_cosim.harness.analysis.outputs import MIN_STEP_DEG, run_analysis
from capsule_cosim.harness.analysis.settling import TRIAL_S
from capsule_cosim.harness.analysis.stability_map import DEFAULT_CAMERA_RATES, DEFAULT_MPC_RATES
from capsule_cosim.harness.analysis.tables import (
    MAP_DELAY_SEARCH_S,
    PAPER_DELAY_SEARCH_S,
    paper_case_summary,
)
from capsule_cosim.harness.cli.paths import path_arg
from capsule_cosim.harness.master import UserError


def _span(rates: Sequence[float]) -> str:
    """``'2..25'``: the first and last of ``rates``, Hz."""
    return f"{rates[0]:g}..{rates[-1]:g}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim analyze``."""
    parser.add_argument(
        "--out",
        type=path_arg,
        default=Path("analysis"),
        help="output folder (default %(default)s/)",
    )
    parser.add_argument(
        "--step-deg",
        type=float,
        default=None,
        help=f"theta0 grid step, deg, in [{MIN_STEP_DEG:g}, 90] (default: the actuation "
        "table's grid)",
    )
    parser.add_argument(
        "--mpc-rates",
        type=str,
        default="",
        help=f"comma-separated MPC rates, Hz (default: {_span(DEFAULT_MPC_RATES)})",
    )
    parser.add_argument(
        "--camera-rates",
        type=str,
        default="",
        help=f"comma-separated camera hold rates, Hz (default: {_span(DEFAULT_CAMERA_RATES)})",
    )
    parser.add_argument(
        "--no-margins",
        action="store_true",
        help="skip the lifted delay and gain margins and the settling predictions (faster)",
    )
    parser.add_argument(
        "--jobs", type=int, default=1, help="processes for the stability map (default 1)"
    )
    parser.add_argument(
        "--max-delay-s",
        type=float,
        default=None,
        help=f"delay-margin search limit, s, at most {TRIAL_S:g} (default: "
        f"{PAPER_DELAY_SEARCH_S:g} for the paper cases, {MAP_DELAY_SEARCH_S:g} for the map)",
    )


def _rates(option: str, text: str, default: Sequence[float]) -> list[float]:
    """Comma-separated rates of ``option``, Hz (``default`` when empty); the analysis
    checks each (:func:`capsule_cosim.harness.analysis.outputs.check_map_rates`)."""
    if not text:
        return list(default)
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"{option} {text!r}: expected comma-separated numbers") from None
    if not vals:
        raise UserError(f"{option} {text!r}: expected at least one rate in Hz")
    return vals


def main(args: argparse.Namespace) -> int:
    """Run the analysis, write every output into ``args.out`` and print the paper cases."""
    table = run_analysis(
        args.out,
        step_deg=args.step_deg,
        mpc_rates=_rates("--mpc-rates", args.mpc_rates, DEFAULT_MPC_RATES),
        camera_rates=_rates("--camera-rates", args.camera_rates, DEFAULT_CAMERA_RATES),
        margins=not args.no_margins,
        jobs=args.jobs,
        max_delay_s=args.max_delay_s,
    )
    for line in paper_case_summary(table.rows):
        print(line)
    print(f"wrote {args.out}/", file=sys.stderr)
    return 0
