"""``capsule-cosim build``: build every FMU, then pack the SSP scenarios.

Each ``ssp_scenarios/<name>/`` source folder is zipped with the FMUs its components
reference into ``<name>.ssp``, and the archive is checked (FMPy's ``read_ssd`` and the
master's loader). Outputs go to the workspace (:mod:`capsule_cosim.harness.workspace`):
``fmus/`` and ``ssp_scenarios/`` of a checkout, the user cache when installed, or
``--dest`` (FMUs and archives together). ``--regenerate-sources`` first rewrites the
sources of the scenarios generated from code, the eight paper scenarios and the fault
scenarios (after a recalibration of ``components/parameters/``). ``--native`` (or
naming a native FMU) also compiles the Python-free FMUs
(:mod:`capsule_cosim.harness.fmu.native`) beside the Python ones and, with ``--native``,
packs the paper scenarios with native physics (``<name>_native.ssp``); with no C
compiler it says so in one line and skips them. ``--component PATH.py:ClassName [--name NAME]``
builds a user's Block into ``NAME.fmu`` instead (:mod:`capsule_cosim.harness.fmu.custom`;
in ``--dest``, default the current folder). ``--doc`` also rewrites ``docs/interface.md``
of a checkout from ``components/registry.py`` (:func:`capsule_cosim.harness.fmu.interface_doc.interface_markdown`).
"""

from __future__ import annotations

import argparse

from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli.paths import path_arg
from capsule_cosim.harness.fmu.build import SCRIPTS, build_fmus
from capsule_cosim.harness.fmu.custom import build_component
from capsule_cosim.harness.fmu.interface_doc import write_interface_doc
from capsule_cosim.harness.fmu.native import NATIVE_MODELS, build_native_fmus
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.resolve import generate_all_sources, pack_all, pack_native
from capsule_cosim.harness.workspace import SCENARIO_SOURCES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim build``."""
    parser.add_argument("names", nargs="*", help="components to build (default: all)")
    parser.add_argument(
        "--dest",
        type=path_arg,
        default=None,
        help="output folder of the FMUs and archives (default: the workspace's)",
    )
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    parser.add_argument(
        "--scenarios",
        type=path_arg,
        default=None,
        help="folder of scenario sources, packed beside them (default: the package's "
        "ssp_scenarios/, packed into the workspace)",
    )
    parser.add_argument(
        "--regenerate-sources",
        action="store_true",
        help="rewrite the paper and fault scenarios' sources from code before packing",
    )
    parser.add_argument("--no-ssp", action="store_true", help="build the FMUs only")
    parser.add_argument(
        "--doc",
        action="store_true",
        help="also rewrite docs/interface.md (the FMU contract) from the component registry",
    )
    parser.add_argument(
        "--native",
        action="store_true",
        help="also build the Python-free (C) FMUs of the plant, drivers, IMU and camera "
        "and pack the paper scenarios with them (<name>_native.ssp)",
    )
    parser.add_argument(
        "--component",
        metavar="PATH.py:ClassName",
        default=None,
        help="build a user's Block (a capsule_cosim.components.base.Block subclass) into an FMU",
    )
    parser.add_argument(
        "--name", default=None, help="model name of the --component FMU (default: the class name)"
    )


def main(args: argparse.Namespace) -> int:
    """Build the FMUs and pack the scenarios (or one user component); print one line per file."""
    if args.dest is not None:
        workspace.prepare_out(args.dest, "--dest")
    if args.component is not None:
        path = build_component(args.component, args.name, args.dest, args.force)
        print(f"{path.stem}: {path}")
        return 0
    if args.name is not None:
        raise UserError("--name needs --component")
    if args.regenerate_sources and args.scenarios is None and not args.no_ssp:
        workspace.require_checkout("--regenerate-sources", "ssp_scenarios/")
    if args.doc:  # before the FMUs are built, not after
        workspace.require_checkout("--doc", "docs/interface.md")
    fmu_dir = args.dest or workspace.fmu_dir()
    scenario_dir = args.scenarios or SCENARIO_SOURCES
    archive_dir = args.dest or (args.scenarios if args.scenarios else workspace.archive_dir())
    if args.scenarios is not None and not args.no_ssp and not args.scenarios.is_dir():
        raise UserError(f"--scenarios {args.scenarios}: no such folder")
    unknown = [n for n in args.names if n not in SCRIPTS and n not in NATIVE_MODELS]
    if unknown:
        known = ", ".join(sorted([*SCRIPTS, *NATIVE_MODELS]))
        raise UserError(f"no component named {', '.join(unknown)} (components: {known})")
    native_names = [n for n in args.names if n in NATIVE_MODELS]
    python_names = [n for n in args.names if n not in NATIVE_MODELS]
    if python_names or not args.names:
        for name, path in build_fmus(fmu_dir, python_names or None, args.force).items():
            print(f"{name}: {path}")
    if args.doc:
        print(f"interface: {write_interface_doc()}")
    native_built = False
    if args.native or native_names:
        native = build_native_fmus(fmu_dir, native_names or None, args.force)
        if native.skipped:
            print(native.skipped)
        for name, path in native.fmus.items():
            print(f"{name}: {path}")
        native_built = args.native and not native.skipped
    if args.no_ssp:
        return 0
    if args.regenerate_sources:
        for d in generate_all_sources(scenario_dir):
            print(f"sources: {d}")
    archives = pack_all(scenario_dir, fmu_dir, archive_dir)
    if not archives:
        raise UserError(f"no scenario sources under {scenario_dir}")
    if native_built:
        archives += pack_native(fmu_dir, archive_dir)
    for a in archives:
        print(f"scenario: {a}")
    return 0
