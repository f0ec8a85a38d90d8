"""The component models a scenario references: an FMU that can run here, or a model
of the component registry that runs in process.

:func:`model_variables` gives a component's variables and refuses a source outside
the archive, a missing or unreadable FMU, one without co-simulation, and one without a
loadable-looking binary for this platform (:func:`check_fmu_binary`).
"""

from __future__ import annotations

import zipfile
from pathlib import Path, PurePosixPath

from fmpy import platform, sharedLibraryExtension

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.master import UserError, Variable, block_variables, read_fmu_variables
from capsule_cosim.harness.ssp.archive import check_sizes
from capsule_cosim.harness.ssp.reader import SsdComponent

BINARY_MAGIC = {
    ".so": (b"\x7fELF",),
    ".dylib": (b"\xcf\xfa\xed\xfe", b"\xca\xfe\xba\xbe"),
    ".dll": (b"MZ",),
}
"""First bytes of a shared library, by file extension (ELF, Mach-O, PE)."""


def check_fmu_binary(fmu: Path, model_identifier: str, where: str, member: str) -> None:
    """Refuse an FMU without a loadable-looking binary for this platform.

    Raises
    ------
    UserError
        The FMU is not a readable zip, a member is too large to extract, the binary
        ``binaries/<platform>/<modelIdentifier><ext>`` is missing (the platforms it has
        are named) or does not start like a shared library of this platform.
    """
    binary = f"binaries/{platform}/{model_identifier}{sharedLibraryExtension}"
    try:
        with zipfile.ZipFile(fmu) as zf:
            check_sizes(f"{where}: FMU {member}", zf)
            names = set(zf.namelist())
            if binary not in names:
                have = sorted(
                    {
                        n.split("/")[1]
                        for n in names
                        if n.count("/") >= 2 and n.startswith("binaries/")
                    }
                )
                raise UserError(
                    f"{where}: FMU {member} has no binary for this platform ({binary}); "
                    f"it has {', '.join(have) or 'no binaries'}"
                )
            with zf.open(binary) as fh:
                head = fh.read(4)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UserError(f"{where}: FMU {member} is not a readable zip archive: {exc}") from None
    magic = BINARY_MAGIC.get(sharedLibraryExtension, ())
    if magic and not head.startswith(magic):
        raise UserError(
            f"{where}: FMU {member}: {binary} is not a shared library of this platform "
            f"(starts with {head!r})"
        )


def registry_variables(model: str) -> dict[str, Variable] | None:
    """The variables of the in-process model called ``model`` (None if there is none)."""
    return block_variables(COMPONENTS[model]) if model in COMPONENTS else None


def model_variables(
    comp: SsdComponent, where: str, root: Path, backend: str, is_archive: bool
) -> dict[str, Variable]:
    """The variables of a component's model: its FMU's, or the registry model's."""
    member = PurePosixPath(comp.source)
    if member.is_absolute() or ".." in member.parts or "://" in comp.source:
        raise UserError(f"{where}: source {comp.source!r} must be a relative archive member")
    fmu = root / comp.source
    if backend == "fmu":
        if not fmu.is_file():
            raise UserError(
                f"{where}: FMU {comp.source} is missing"
                + (
                    " from the archive"
                    if is_archive
                    else " (a source folder without FMUs runs with --backend inprocess)"
                )
            )
        try:
            md, variables, _ = read_fmu_variables(fmu)
        except Exception as exc:
            raise UserError(f"{where}: FMU {comp.source} is unreadable: {exc}") from None
        if md.coSimulation is None:
            raise UserError(f"{where}: FMU {comp.source} does not support co-simulation")
        check_fmu_binary(fmu, str(md.coSimulation.modelIdentifier), where, comp.source)
        return variables
    found = registry_variables(member.stem)
    if found is None:
        raise UserError(
            f"{where}: model {member.stem!r} (from {comp.source}) has no in-process "
            "implementation; use --backend fmu"
        )
    return found
