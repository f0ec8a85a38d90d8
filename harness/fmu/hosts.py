"""What a C host needs to load the FMUs: the process environment of each kind.

A Python FMU runs this interpreter's Python in the host's process: the host needs a
site-packages holding the components' dependencies on ``PYTHONPATH``
(:func:`site_packages`), as docs/interface.md states. The FMU's binary loads this
interpreter's libpython (:func:`libpython`) itself where the process has none; an FMU
built without a C compiler needs it preloaded (``LD_PRELOAD``). A native FMU needs neither, and
runs with no Python setting at all. :func:`compile_host` builds a C host program
against the vendored FMI 2.0 headers.
"""

from __future__ import annotations

import os
import subprocess
import sysconfig
from collections.abc import Mapping, Sequence
from pathlib import Path

from capsule_cosim.harness.fmu.native import FMI2_DIR, compiler


def libpython() -> Path:
    """This interpreter's shared libpython (``LIBDIR/INSTSONAME``)."""
    return Path(str(sysconfig.get_config_var("LIBDIR"))) / str(
        sysconfig.get_config_var("INSTSONAME")
    )


def site_packages() -> str:
    """This interpreter's site-packages folders, as a ``PYTHONPATH`` value."""
    paths = sysconfig.get_paths()
    return os.pathsep.join(dict.fromkeys(paths[k] for k in ("purelib", "platlib")))


def native_host_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default this environment) without any Python or loader setting."""
    env = dict(os.environ if base is None else base)
    return {k: v for k, v in env.items() if not k.startswith(("PYTHON", "LD_"))}


def python_host_env(
    pythonpath: str | None = None,
    base: Mapping[str, str] | None = None,
    preload: bool = False,
) -> dict[str, str]:
    """:func:`native_host_env` plus the documented settings of a Python FMU's host.

    Parameters
    ----------
    pythonpath : str, optional
        ``PYTHONPATH``; default :func:`site_packages`.
    base : mapping, optional
        The environment to start from; default this process's.
    preload : bool
        Also preload :func:`libpython` (``LD_PRELOAD``), as a host of an FMU built
        without a C compiler must.
    """
    env = native_host_env(base)
    env.update(
        PYTHONPATH=site_packages() if pythonpath is None else pythonpath,
        OPENBLAS_NUM_THREADS="1",
    )
    if preload:
        env["LD_PRELOAD"] = str(libpython())
    return env


def compile_host(source: Path, exe: Path, flags: Sequence[str] = ("-O2",)) -> Path:
    """Compile the C host ``source`` into ``exe`` with the system C compiler.

    Parameters
    ----------
    source : Path
        One C file including ``fmi2Functions.h`` (the vendored FMI 2.0 headers).
    exe : Path
        The program to write (its folder is created).
    flags : sequence of str
        Compiler flags beside ``-std=c99``, the header folder and ``-ldl``.

    Raises
    ------
    RuntimeError
        No C compiler, or the compilation failed (its first error line).
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError(f"no C compiler (cc) to build {source.name}")
    exe.parent.mkdir(parents=True, exist_ok=True)
    cmd = [*cc, "-std=c99", *flags, f"-I{FMI2_DIR}", "-o", str(exe), str(source), "-ldl"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        errors = [ln for ln in (proc.stderr or proc.stdout).splitlines() if "error" in ln]
        raise RuntimeError(f"compiling {source.name} failed: {(errors or ['?'])[0].strip()}")
    return exe
