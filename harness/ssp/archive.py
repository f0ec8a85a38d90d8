"""``.ssp`` archives: pack a scenario's sources with its FMUs, and extract one safely.

An archive holds the sources (``SystemStructure.ssd``, ``resources/<component>.ssv``)
and the FMUs at the members the components name (``resources/<Model>.fmu``), stored
uncompressed. Its bytes follow from its contents alone (:func:`write_member`).

Extraction is bounded: a member larger than :data:`MAX_MEMBER_BYTES`, an archive
larger than :data:`MAX_TOTAL_BYTES` in all, or a member that expands more than
:data:`MAX_RATIO` times its compressed size (a zip bomb) is refused before anything is
written. The sizes are those the archive declares; the extraction stops at them.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.ssp.osp import SSD_NAME
from capsule_cosim.harness.ssp.reader import read_ssp

MAX_MEMBER_BYTES = 2**30 - 1
"""Largest member extracted, bytes (below 1 GiB)."""
MAX_TOTAL_BYTES = 4 * 2**30
"""Largest sum of the extracted members, bytes."""
MAX_RATIO = 200
"""Largest ratio of a member's size to its compressed size (members over 1 MiB)."""
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
"""The time stamp of every member this package writes (the earliest a zip holds)."""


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
    with atomic_zip(archive) as zf:
        write_folder(zf, source_dir)
        for member, fmu in sorted(fmus.items()):
            write_member(zf, member, fmu.read_bytes(), zipfile.ZIP_STORED)
    return archive


@contextmanager
def atomic_zip(path: Path) -> Iterator[zipfile.ZipFile]:
    """A zip written beside ``path`` under a name of its own, which takes ``path`` once
    complete (mode 0644): two processes writing one archive (two runs building one
    cache) never write into one file, and a failed write leaves ``path`` as it was."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}-", suffix=".tmp", dir=path.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as fh, zipfile.ZipFile(fh, "w") as zf:
            yield zf
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_folder(zf: zipfile.ZipFile, folder: Path) -> None:
    """Write every file under ``folder`` into ``zf`` (:func:`write_member`), in name
    order, each as its path relative to ``folder``."""
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            write_member(zf, path.relative_to(folder).as_posix(), path.read_bytes())


def write_member(
    zf: zipfile.ZipFile,
    member: str,
    data: bytes,
    compress_type: int = zipfile.ZIP_DEFLATED,
    mode: int = 0o644,
) -> None:
    """Write ``data`` as ``member`` of ``zf`` with :data:`ZIP_DATE` and a Unix ``mode``:
    the archive's bytes depend on its contents alone, not on when its files were made."""
    info = zipfile.ZipInfo(member, date_time=ZIP_DATE)
    info.compress_type = compress_type
    info.external_attr = mode << 16
    info.create_system = 3
    zf.writestr(info, data, compresslevel=9 if compress_type == zipfile.ZIP_DEFLATED else None)


def safe_extract(archive: Path, dest: Path) -> None:
    """Extract a zip, refusing absolute member paths and members that leave ``dest``.

    Raises
    ------
    UserError
        The archive is not a readable zip, a member's path is absolute or would be
        extracted outside ``dest`` (zip-slip), or a member or the whole is too large or
        too highly compressed; nothing is extracted then.
    """
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UserError(f"file {archive}: not a readable SSP (zip) archive: {exc}") from None
    root = dest.resolve()
    with zf:
        check_sizes(f"file {archive}", zf)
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


def check_sizes(label: str, zf: zipfile.ZipFile) -> None:
    """Refuse a zip whose members are too large or too highly compressed to extract.

    Raises
    ------
    UserError
        Starting with ``label`` (the archive in words), naming the member and its sizes.
    """
    total = 0
    for info in zf.infolist():
        total += info.file_size
        _check_size(label, info, total)


def _check_size(label: str, info: zipfile.ZipInfo, total: int) -> None:
    name, size = info.filename, info.file_size
    if size > MAX_MEMBER_BYTES:
        raise UserError(
            f"{label}: member {name!r} is {size} bytes, over the limit of {MAX_MEMBER_BYTES} bytes"
        )
    if size > 2**20 and size > MAX_RATIO * max(info.compress_size, 1):
        raise UserError(
            f"{label}: member {name!r} expands {size / max(info.compress_size, 1):.0f} "
            f"times ({info.compress_size} to {size} bytes), over the limit of {MAX_RATIO} "
            "(a zip bomb?)"
        )
    if total > MAX_TOTAL_BYTES:
        raise UserError(
            f"{label}: members add up to over {MAX_TOTAL_BYTES} bytes (at {name!r}), over the limit"
        )
