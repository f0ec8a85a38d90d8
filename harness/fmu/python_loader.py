"""The binary of a Python FMU: a small C library that loads libpython, then pythonfmu.

pythonfmu's loader library runs an FMU's Python code in the importer's process but is
not linked against libpython, so a C host had to preload it. A Python FMU therefore
ships two libraries in ``binaries/linux64/``: ``<modelIdentifier>.so``, compiled from
``c/python_loader.c``, which makes this interpreter's libpython available where the
process has none (a C host) and forwards every FMI 2.0 function, checking each call
against the FMU's variable table (:func:`variable_table`, ``c/guard.c``) as the native
FMUs check theirs, and pythonfmu's own ``libpythonfmu-export.so``. Where no C compiler
is installed, the compiler fails on these files (one warning), or this Python has no
shared libpython, the FMU ships pythonfmu's library alone under the model's name, and a
C host preloads libpython (``docs/interface.md``).
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fmpy.model_description import ModelDescription

SOURCE = Path(__file__).with_name("c") / "python_loader.c"
"""C source of the FMU binary (with :data:`SOURCES`)."""
SOURCES = (SOURCE, SOURCE.with_name("guard.c"))
"""The C files compiled into the FMU binary."""
HEADER = SOURCE.with_name("guard.h")
"""Their shared header, which also describes the format of :func:`variable_table`."""
VARIABLE_TABLE = "capsule_cosim_variables.txt"
"""File name, in an FMU's ``resources/``, of the table the binary reads (``VARIABLE_TABLE``
in ``c/guard.h``)."""
PYTHONFMU_LOADER = "libpythonfmu-export.so"
"""File name of pythonfmu's loader beside it (the name ``c/python_loader.c`` opens)."""
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra")
LIBS = ("-ldl", "-lpthread")


class LoaderBuildError(RuntimeError):
    """The C compiler rejected ``c/python_loader.c`` (the message names the first error)."""


def _libpython() -> Path | None:
    # lazily: harness.fmu.native imports harness.fmu.build, which imports this module
    from capsule_cosim.harness.fmu.hosts import libpython

    lib = libpython()
    return lib if lib.is_file() else None


def identity() -> str | None:
    """What the binary is made from (source, compiler, libpython), or None if not made.

    It enters an FMU's content hash, so that a new compiler or interpreter rebuilds it.
    """
    from capsule_cosim.harness.fmu.native.build import (
        compiler,
        compiler_identity,
        platform_folder,
    )

    cc, lib = compiler(), _libpython()
    if cc is None or lib is None or platform_folder() != ("linux64", ".so"):
        return None
    code = [f.read_bytes().hex() for f in (*SOURCES, HEADER)]
    parts = (*code, compiler_identity(cc), str(lib), home(), *CFLAGS, *LIBS)
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:12]


def home() -> str:
    """This interpreter's home, ``prefix:exec_prefix`` (the form of ``PYTHONHOME``): what
    the binary gives the interpreter of the libpython it loads from its build path."""
    return f"{sys.base_prefix}:{sys.base_exec_prefix}"


def compile_loader(libpython: Path, out: Path) -> Path:
    """Compile ``c/python_loader.c`` into ``out``, to load ``libpython`` when needed.

    Parameters
    ----------
    libpython : Path
        The shared libpython to load where the process has none; its file name is also
        tried on the dynamic loader's search path.
    out : Path
        The library to write.

    Raises
    ------
    LoaderBuildError
        No C compiler, or the compilation failed.
    """
    from capsule_cosim.harness.fmu.native.build import FMI2_DIR, compiler

    cc = compiler()
    if cc is None:
        raise LoaderBuildError("no C compiler (cc) to build the Python FMUs' binary")
    defines = (
        f'-DCAPSULE_LIBPYTHON="{libpython}"',
        f'-DCAPSULE_LIBPYTHON_NAME="{libpython.name}"',
        f'-DCAPSULE_PYTHONHOME="{home()}"',
    )
    cmd = [*cc, *CFLAGS, f"-I{FMI2_DIR}", *defines, "-o", str(out), *map(str, SOURCES), *LIBS]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        errors = [ln for ln in proc.stderr.splitlines() if "error" in ln] or [proc.stderr]
        raise LoaderBuildError(f"{SOURCE.name}: {cc[0]} failed: {errors[0].strip()}")
    return out


def loader_binary() -> bytes | None:
    """The compiled binary for this interpreter's libpython, or None (see the module).

    None also when the compiler fails on it (with one warning on stderr): the FMU then
    ships pythonfmu's loader alone, and records a hash that the next build finds stale.
    """
    made_of, lib = identity(), _libpython()
    if made_of is None or lib is None:
        return None
    return _compiled(made_of, lib)


@functools.cache
def _compiled(made_of: str, libpython: Path) -> bytes | None:
    # A compiler that cannot build it (no libc headers, say) leaves the FMUs usable:
    # one warning per process, and pythonfmu's loader alone.
    try:
        with tempfile.TemporaryDirectory(prefix="capsule_loader_") as tmp:
            return compile_loader(libpython, Path(tmp) / "loader.so").read_bytes()
    except LoaderBuildError as exc:
        print(
            f"capsule-cosim: warning: {exc}; the Python FMUs ship pythonfmu's loader alone, "
            "and a C host must preload libpython (docs/interface.md)",
            file=sys.stderr,
        )
        return None


def variable_table(model_description: ModelDescription) -> bytes:
    """The table the FMU binary checks its calls against, from the FMU's model description.

    The format is the one ``c/guard.h`` states: the GUID, the two FMU-state
    capabilities, the number of value references, then one line per variable (value
    reference, type, causality, name).

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
        The FMU's model description, as FMPy reads it.

    Returns
    -------
    bytes
        Text of ``resources/capsule_cosim_variables.txt``.
    """
    cosim = model_description.coSimulation
    rows = sorted(
        (v.valueReference, v.type, v.causality, v.name) for v in model_description.modelVariables
    )
    lines = [
        "capsule-cosim variables 1",
        f"guid {model_description.guid}",
        *(
            f"{f} {int(bool(cosim is not None and getattr(cosim, f)))}"
            for f in ("canGetAndSetFMUstate", "canSerializeFMUstate")
        ),
        f"size {max((r[0] for r in rows), default=-1) + 1}",
        *(f"{vr} {kind} {causality} {name}" for vr, kind, causality, name in rows),
    ]
    return ("\n".join(lines) + "\n").encode()
