"""``capsule-cosim build``: build every FMU into ``fmus/``, then pack the SSP scenarios.

Each ``ssp_scenarios/<name>/`` source folder is zipped with the FMUs its components
reference into ``ssp_scenarios/<name>.ssp``, and the archive is checked (FMPy's
``read_ssd`` and the master's loader). ``--regenerate-sources`` first rewrites the
eight paper scenarios' sources from code (after a recalibration of
``components/parameters.py``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.errors import UserError
from harness.fmu_build import build_fmus


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim build``."""
    parser.add_argument("names", nargs="*", help="components to build (default: all)")
    parser.add_argument("--dest", type=Path, default=None, help="FMU folder (default: fmus/)")
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    parser.add_argument(
        "--scenarios", type=Path, default=None, help="scenario folder (default: ssp_scenarios/)"
    )
    parser.add_argument(
        "--regenerate-sources",
        action="store_true",
        help="rewrite the eight paper scenarios' sources from code before packing",
    )
    parser.add_argument("--no-ssp", action="store_true", help="build the FMUs only")


def pack_all(scenario_dir: Path, fmu_dir: Path) -> list[Path]:
    """Pack every ``scenario_dir/<name>/`` into ``scenario_dir/<name>.ssp`` and check it."""
    from harness.ssp import SSD_NAME, load_scenario, pack

    out = []
    for src in sorted(p.parent for p in scenario_dir.glob(f"*/{SSD_NAME}")):
        archive = pack(src, scenario_dir / f"{src.name}.ssp", fmu_dir)
        load_scenario(archive, backend="fmu").cleanup()
        out.append(archive)
    return out


def main(args: argparse.Namespace) -> int:
    """Build the FMUs and pack the scenarios; print one line per file."""
    from harness.scenarios import REPO, SCENARIO_DIR, generate_sources

    fmu_dir = args.dest or REPO / "fmus"
    scenario_dir = args.scenarios or SCENARIO_DIR
    for name, path in build_fmus(fmu_dir, args.names or None, args.force).items():
        print(f"{name}: {path}")
    if args.no_ssp:
        return 0
    if args.regenerate_sources:
        for d in generate_sources(scenario_dir):
            print(f"sources: {d}")
    archives = pack_all(scenario_dir, fmu_dir)
    if not archives:
        raise UserError(f"no scenario sources under {scenario_dir}")
    for a in archives:
        print(f"scenario: {a}")
    return 0
