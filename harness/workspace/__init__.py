"""Where the sources are read and the build outputs written.

The sources (``components/``, ``fmus/``, ``ssp_scenarios/``) sit side by side under one
root: the checkout in a development install, ``site-packages/capsule_cosim`` in an
installed wheel. Build outputs (the ``.fmu`` files and the packed ``.ssp`` archives) go
beside the sources in a checkout, and to the user's cache folder (``platformdirs``)
when installed, never into ``site-packages``. ``CAPSULE_COSIM_CACHE`` overrides the
cache folder.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import platformdirs

import capsule_cosim.components as _components
from capsule_cosim.harness.master.errors import UserError

APP_NAME = "capsule-cosim"
CACHE_ENV = "CAPSULE_COSIM_CACHE"

SOURCE_ROOT = Path(_components.__file__).resolve().parent.parent
"""Folder holding ``components/``, ``fmus/`` and ``ssp_scenarios/``."""

SCENARIO_SOURCES = SOURCE_ROOT / "ssp_scenarios"
"""Folder of the scenario sources, one sub-folder per scenario."""


def is_checkout(root: Path = SOURCE_ROOT) -> bool:
    """True when ``root`` is a source checkout (it holds the project's ``pyproject.toml``)."""
    return (root / "pyproject.toml").is_file()


def require_checkout(option: str, what: str) -> None:
    """Refuse ``option``, which rewrites ``what`` among the sources, in an installed package.

    The sources of an installed wheel belong to its ``site-packages``, which a command
    never writes.
    """
    if not is_checkout():
        raise UserError(
            f"{option} rewrites {what} of a source checkout; this is an installed package"
        )


def output_root() -> Path:
    """Root of the build outputs: the checkout, or the user cache when installed."""
    if CACHE_ENV in os.environ:
        root = Path(os.environ[CACHE_ENV])
        if not os.environ[CACHE_ENV] or (root.exists() and not root.is_dir()):
            raise UserError(f"{CACHE_ENV}={os.environ[CACHE_ENV]!r}: not a folder")
        return root
    if is_checkout():
        return SOURCE_ROOT
    return Path(platformdirs.user_cache_dir(APP_NAME))


def log_stderr(line: str) -> None:
    """Print one line to stderr (the commands' default log)."""
    print(line, file=sys.stderr)


def build_output_hint(path: str | os.PathLike[str] | None) -> str:
    """A note for an error on ``path``: where the build outputs are and how to move
    them, if ``path`` is among them (a read-only cache or checkout); else ''."""
    if path is None:
        return ""
    try:
        root = output_root().resolve()
        Path(os.fsdecode(path)).resolve().relative_to(root)
    except (UserError, OSError, ValueError):
        return ""
    return f" (the build outputs are in {root}; {CACHE_ENV} may name another folder)"


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path``, under a name of its own, that takes ``path``
    (mode 0644) once the block has written it: a reader, or a kill, sees the whole old
    file or the whole new one, never part of one, and a failed write leaves ``path`` as
    it was."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}-", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def prepare_out(out: Path, option: str = "--out") -> Path:
    """Make sure the output folder ``out`` exists and this process can write into it.

    Called before any work, so that an unusable folder stops a command at once.

    Parameters
    ----------
    out : Path
        The folder.
    option : str
        The command-line option that named it, for the message.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    UserError
        ``out`` is a file, cannot be created, or cannot be written.
    """
    if out.exists() and not out.is_dir():
        raise UserError(f"{option} {out}: is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-check-"):
            pass
    except OSError as exc:
        raise UserError(f"{option} {out}: cannot write there ({exc.strerror or exc})") from None
    return out


def check_earlier_output(
    out: Path, writes: Sequence[str], readme_title: str, option: str = "--out"
) -> None:
    """Refuse an output folder holding a file a command would overwrite, unless the
    folder is an earlier output of that command.

    An earlier output is recognised by its ``README.md``, whose first line is the
    command's heading ``# readme_title``; any other folder holding one of ``writes``
    (a project's own ``README.md`` under ``--out .``, say) is left untouched.

    Parameters
    ----------
    out : Path
        The output folder (it may not exist yet).
    writes : sequence of str
        The names of the files the command writes into it.
    readme_title : str
        The title of the ``README.md`` the command writes.
    option : str
        The command-line option that named the folder, for the message.

    Raises
    ------
    UserError
        ``out`` holds one of ``writes`` and is not an earlier output of the command.
    """
    taken = [name for name in writes if (out / name).exists()]
    if not taken:
        return
    try:
        with open(out / "README.md", encoding="utf-8") as fh:
            first = fh.readline().rstrip("\n")
    except (OSError, UnicodeDecodeError):
        first = ""
    if first != f"# {readme_title}":
        raise UserError(
            f"{option} {out}: holds {taken[0]}, which is not from an earlier output of this "
            "command (its README.md would start with "
            f"'# {readme_title}'); choose an empty folder"
        )


def fmu_dir() -> Path:
    """Folder the built ``.fmu`` files are written to and read from."""
    return output_root() / "fmus"


def archive_dir() -> Path:
    """Folder the packed ``.ssp`` archives are written to and read from."""
    return output_root() / "ssp_scenarios"


_PROCESS_FOLDERS: list[Path] = []


def process_folder(prefix: str, parent: Path | None = None) -> Path:
    """A new temporary folder that lives as long as this process.

    It is removed at exit, and by :func:`remove_process_folders`, which a process ended
    with ``os._exit`` (a step stuck in native code) calls first, since that skips the
    exit handlers.
    """
    folder = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    _PROCESS_FOLDERS.append(folder)
    return folder


def remove_process_folders() -> None:
    """Remove every folder :func:`process_folder` made in this process."""
    while _PROCESS_FOLDERS:
        shutil.rmtree(_PROCESS_FOLDERS.pop(), ignore_errors=True)


atexit.register(remove_process_folders)
