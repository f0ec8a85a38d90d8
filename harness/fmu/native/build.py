"""Compile the native FMUs with the system C compiler and package them, incrementally.

Archive layout (``<Model>Native.fmu``)::

    modelDescription.xml                         the Python twin's variables (description.py)
    binaries/linux64/<Model>Native.so            compiled here; needs only libc and libm
    sources/*.c, *.h                             everything needed to rebuild it elsewhere
    documentation/licenses/fmi2-headers-BSD-2-Clause.txt   license of the FMI headers
    resources/capsule_cosim_build.json           content hash (rebuild check)

The binary is rebuilt only when the generated sources, the model description, the
compiler flags or the compiler's version line change. With no C compiler, or on a
platform without an FMI 2.0 binary folder here, nothing is built and the reason is
returned as one line. ``CC`` names the compiler (default ``cc``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from capsule_cosim.harness import workspace
from capsule_cosim.harness.fmu.build import MANIFEST, _write_zip, stored_hash
from capsule_cosim.harness.fmu.native.codegen import NATIVE_MODELS, NativeModel, generated_sources
from capsule_cosim.harness.fmu.native.description import NO_GUID, content_guid, model_description
from capsule_cosim.harness.master import UserError

C_DIR = Path(__file__).with_name("c")
"""Hand-written C sources of the native models."""
FMI2_DIR = Path(__file__).with_name("fmi2")
"""The vendored FMI 2.0 standard headers and their license."""
FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
COMMON_SOURCES = ("capsule_fmu.h", "capsule_fmu.c")
CFLAGS = (
    "-std=c99",
    "-O2",
    "-ffp-contract=off",  # no fused multiply-add: the Python model's rounding
    "-fPIC",
    "-shared",
    "-fvisibility=hidden",
    "-Wall",
    "-Wextra",
)
LIBS = ("-lm",)
LICENSE_ENTRY = "documentation/licenses/fmi2-headers-BSD-2-Clause.txt"
BUILDER_VERSION = "1"


class NativeBuildError(UserError):
    """The C compiler rejected a native FMU's sources (the message names FMU and error)."""


@dataclass(frozen=True)
class NativeBuild:
    """Result of :func:`build_native_fmus`.

    Attributes
    ----------
    fmus : dict
        Native model identifier -> archive path (empty when skipped).
    skipped : str or None
        One line saying why nothing was built, or None.
    """

    fmus: dict[str, Path] = field(default_factory=dict)
    skipped: str | None = None


def compiler() -> list[str] | None:
    """The C compiler command (``$CC``, default ``cc``), or None when it is not installed."""
    words = shlex.split(os.environ.get("CC") or "cc")
    if not words or shutil.which(words[0]) is None:
        return None
    return [str(shutil.which(words[0])), *words[1:]]


def platform_folder() -> tuple[str, str] | None:
    """FMI 2.0 binary folder and library suffix of this platform, or None if unsupported."""
    machine = platform.machine().lower()
    if sys.platform.startswith("linux") and machine in ("x86_64", "amd64"):
        return "linux64", ".so"
    if sys.platform == "darwin" and machine in ("x86_64", "arm64"):
        return "darwin64", ".dylib"
    return None


def skip_reason() -> str | None:
    """None when the native FMUs can be built here, else one line saying why not."""
    if platform_folder() is None:
        return (
            f"native FMUs skipped: no FMI 2.0 binary folder for {sys.platform} "
            f"{platform.machine()} (rebuild them from their sources/)"
        )
    if compiler() is None:
        cc = os.environ.get("CC") or "cc"
        return f"native FMUs skipped: no C compiler ({cc!r} not found; install one or set CC)"
    return None


@functools.cache
def _version_line(cc: tuple[str, ...]) -> str:
    try:
        out = subprocess.run([*cc, "--version"], capture_output=True, text=True, check=False)
    except OSError:
        return cc[0]
    lines = out.stdout.strip().splitlines()
    return lines[0] if lines else cc[0]


def compiler_identity(cc: list[str]) -> str:
    """The first line of ``cc --version`` (the compiler's name and version), once per process."""
    return _version_line(tuple(cc))


def source_files(model: NativeModel, guid: str) -> dict[str, bytes]:
    """Every file of the archive's ``sources/`` (name -> content), with the GUID given."""
    files: dict[str, bytes] = {n: (FMI2_DIR / n).read_bytes() for n in FMI2_HEADERS}
    for name in (*COMMON_SOURCES, *model.sources):
        files[name] = (C_DIR / name).read_bytes()
    for name, text in generated_sources(model, guid).items():
        files[name] = text.encode("utf-8")
    return dict(sorted(files.items()))


def _c_files(files: dict[str, bytes]) -> list[str]:
    return [n for n in files if n.endswith(".c")]


def _compile(model: NativeModel, files: dict[str, bytes], cc: list[str], suffix: str) -> bytes:
    """Compile ``files`` into the model's shared library and return its bytes."""
    with tempfile.TemporaryDirectory(prefix="capsule_native_") as tmp:
        src = Path(tmp)
        for name, data in files.items():
            (src / name).write_bytes(data)
        out = f"{model.name}{suffix}"
        cmd = [*cc, *CFLAGS, "-o", out, *_c_files(files), *LIBS]
        proc = subprocess.run(cmd, cwd=src, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            errors = [ln for ln in proc.stderr.splitlines() if "error" in ln] or [
                proc.stderr.strip() or f"exit status {proc.returncode}"
            ]
            raise NativeBuildError(f"native FMU {model.name}: {cc[0]} failed: {errors[0]}")
        return (src / out).read_bytes()


def build_native_fmu(name: str, dest: Path, force: bool = False) -> Path:
    """Build ``dest/<name>.fmu`` unless an up-to-date one exists.

    Parameters
    ----------
    name : str
        Native model identifier (a key of :data:`NATIVE_MODELS`).
    dest : Path
        Output folder.
    force : bool
        Rebuild even when the stored hash matches.

    Returns
    -------
    Path
        The archive.

    Raises
    ------
    NativeBuildError
        No compiler, no binary folder for this platform, or a compilation error.
    """
    if name not in NATIVE_MODELS:
        raise KeyError(f"no native FMU {name!r}; known: {', '.join(NATIVE_MODELS)}")
    reason = skip_reason()
    if reason is not None:
        raise NativeBuildError(reason)
    cc = compiler()
    folder = platform_folder()
    assert cc is not None and folder is not None
    model = NATIVE_MODELS[name]
    draft = source_files(model, NO_GUID)
    c_files = _c_files(draft)
    texts = [model_description(model, c_files)]
    texts += [f"{n}\n{data.decode('utf-8')}" for n, data in draft.items()]
    guid = content_guid(*texts, " ".join(CFLAGS + LIBS))
    files = source_files(model, guid)
    xml = model_description(model, c_files, guid)
    fmu_hash = hashlib.sha256(
        "\0".join([BUILDER_VERSION, guid, compiler_identity(cc), " ".join(cc)]).encode()
    ).hexdigest()[:12]
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / f"{name}.fmu"
    if not force and target.exists() and stored_hash(target) == fmu_hash:
        return target
    arch, suffix = folder
    entries: dict[str, bytes] = {
        "modelDescription.xml": xml.encode("utf-8"),
        f"binaries/{arch}/{name}{suffix}": _compile(model, files, cc, suffix),
        LICENSE_ENTRY: (FMI2_DIR / "LICENSE.txt").read_bytes(),
    }
    entries.update({f"sources/{n}": data for n, data in files.items()})
    manifest = {"model": name, "builder": BUILDER_VERSION, "fmu": fmu_hash, "guid": guid}
    entries[MANIFEST] = (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode()
    _write_zip(target, entries)
    return target


def build_native_fmus(
    dest: Path | None = None, names: Iterable[str] | None = None, force: bool = False
) -> NativeBuild:
    """Build the native FMUs, or say in one line why they cannot be built here.

    Parameters
    ----------
    dest : Path, optional
        Output folder; default the workspace's FMU folder (beside the Python FMUs).
    names : iterable of str, optional
        Native model identifiers; default all four.
    force : bool
        Rebuild even when up to date.

    Returns
    -------
    NativeBuild
        The archives, or the reason for skipping them.
    """
    selected = list(NATIVE_MODELS) if names is None else list(names)
    unknown = [n for n in selected if n not in NATIVE_MODELS]
    if unknown:
        raise UserError(f"no native FMU {unknown[0]!r}; known: {', '.join(NATIVE_MODELS)}")
    reason = skip_reason()
    if reason is not None:
        return NativeBuild(skipped=reason)
    out = Path(dest) if dest is not None else workspace.fmu_dir()
    return NativeBuild(fmus={n: build_native_fmu(n, out, force) for n in selected})
