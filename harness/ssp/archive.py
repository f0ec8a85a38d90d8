"""``.ssp`` archives: pack a scenario's sources with its FMUs, and extract one safely.

An archive holds the sources (``SystemStructure.ssd``, ``resources/<component>.ssv``)
and the FMUs at the members the components name (``resources/<Model>.fmu``), stored
uncompressed.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path, PurePosixPath

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.ssp.osp import SSD_NAME
from capsule_cosim.harness.ssp.reader import read_ssp


def pack(source_dir: Path, archive: Path, fmu_dir: Path) -> Path:
    """Zip a scenario's sources with the FMUs its components reference.

    Parameters
    ----------
    source_dir : Path
        ``ssp_scenarios/<name>/``.
    archive : Path
        The ``.ssp`` to write (replaced atomically).
    fmu_dir : Path
        Folder holding ``<Model>.fmu``.

    Returns
    -------
    Path
        ``archive``.

    Raises
    ------
    UserError
        The sources do not read (:func:`capsule_cosim.harness.ssp.reader.read_ssp`) or an
        FMU is not in ``fmu_dir``.
    """
    source_dir = Path(source_dir)
    fmus: dict[str, Path] = {}
    for comp in read_ssp(source_dir).components:
        fmu = Path(fmu_dir) / PurePosixPath(comp.source).name
        if not fmu.is_file():
            raise UserError(
                f"file {source_dir / SSD_NAME}: component {comp.name}: "
                f"FMU {fmu} not found (run `capsule-cosim build`)"
            )
        fmus[comp.source] = fmu
    tmp = archive.with_suffix(".ssp.tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(source_dir.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(source_dir).as_posix())
        for member, fmu in sorted(fmus.items()):
            zf.write(fmu, member, compress_type=zipfile.ZIP_STORED)
    os.replace(tmp, archive)
    return archive


def safe_extract(archive: Path, dest: Path) -> None:
    """Extract a zip, refusing absolute member paths and members that leave ``dest``.

    Raises
    ------
    UserError
        The archive is not a readable zip, or a member's path is absolute or would be
        extracted outside ``dest`` (zip-slip); nothing is extracted then.
    """
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UserError(f"file {archive}: not a readable SSP (zip) archive: {exc}") from None
    root = dest.resolve()
    with zf:
        for info in zf.infolist():
            name = info.filename
            if (
                name.startswith(("/", "\\"))
                or PurePosixPath(name).is_absolute()
                or (len(name) > 1 and name[1] == ":")
            ):
                raise UserError(f"file {archive}: member {name!r} has an absolute path")
            target = (root / name).resolve()
            if target != root and root not in target.parents:
                raise UserError(
                    f"file {archive}: member {name!r} would be extracted outside the "
                    "extraction folder (zip-slip)"
                )
        zf.extractall(root)
