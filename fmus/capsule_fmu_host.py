"""What a Python FMU does for the process that loads it: library lifetime, exit, imports.

The adapter (:mod:`fmus.capsule_fmu_adapter`) calls these from its slave; inside an
FMU this module is stored beside it as ``resources/capsule_fmu_host_<hash>.py``. It
imports nothing outside the standard library, so it works before the FMU's
dependencies are found. It also imports the FMU's private copy of ``components``
(:func:`private_registry`), so that two FMUs, or the host, never share one.

The interpreter's shutdown in a host that is not Python
-------------------------------------------------------
In a C host, pythonfmu's loader library starts the interpreter on a worker thread of
its own at the first fmi2Instantiate and stops it (``Py_Finalize`` on that thread)
from the destructor of a static object, that is from the process's exit handlers.
Exit handlers run in the reverse order of their registration, and the C++ extension
modules the components import (scipy's ``_uarray``, for one) register the static
destructors of the Python references they hold when they are loaded, after the
loader library. They therefore run first, release those references without the
interpreter lock, and the references are released a second time when ``Py_Finalize``
frees the modules: the heap is corrupted and the process dies (SIGSEGV, or a glibc
abort) after a successful fmi2FreeInstance. :func:`guard_exit` registers the loader's
own teardown, ``finalizePythonInterpreter`` (the function its library destructor
calls), as an exit handler once more each time modules were imported, so it runs
before the destructors of everything loaded until then, as in the ``python`` program,
which finalises before ``exit``. Later calls of it, including the loader's own, find
the interpreter stopped and do nothing; where the host started the interpreter
itself, the loader has nothing to stop and neither call does anything.

The loader's own teardown, in any host
--------------------------------------
The loader keeps its interpreter state in a static ``std::shared_ptr``, whose
destructor runs among the exit handlers, and resets the same pointer once more from
its library destructor (``_dl_fini``, after the exit handlers). That second reset
releases the control block the first one already freed: a write into freed heap,
which aborts the process at exit now and then ("corrupted double-linked list") even
in a Python host (FMPy, this project's master), where pythonfmu neither starts nor
stops the interpreter. A teardown run before the static destructor leaves the
pointer empty, and both later resets do nothing; so in a Python host
:func:`guard_exit` registers it once for each pinned library.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib
import json
import os
import site
import sys
import threading
from pathlib import Path
from types import ModuleType

DEPENDENCIES = ("numpy", "scipy", "osqp", "daqp", "filterpy")
"""Modules the components import from the importing interpreter (not stored in the FMU)."""

FINALIZER = "finalizePythonInterpreter"
"""The exported function of pythonfmu's loader library that stops the interpreter."""

LINUX = sys.platform.startswith("linux")
EMBEDDED = not sys.orig_argv
"""True when no Python command line started this interpreter (an FMU loader or an
embedding host did)."""

_STATE_NAME = "_capsule_fmu_host_state"
"""``sys.modules`` key of the state shared by every FMU in the process (whatever its build)."""


class ProcessState:
    """Loader libraries of the FMUs in this process and what was registered for them.

    Attributes
    ----------
    lock : threading.Lock
        Guards the two others.
    finalizers : dict
        Loader library path -> address of its ``finalizePythonInterpreter``.
    registered : tuple of int or None
        (number of modules, number of libraries) at the last registration.
    once : set of str
        Loader libraries whose teardown is registered (in a Python host, once each).
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.finalizers: dict[str, int] = {}
        self.registered: tuple[int, int] | None = None
        self.once: set[str] = set()


def _shared_state() -> ProcessState:
    """The one :class:`ProcessState` of the process (an FMU of another build may own it)."""
    global _STATE
    if _STATE is None:
        holder = sys.modules.get(_STATE_NAME)
        if holder is None:
            fresh = ModuleType(_STATE_NAME, "Loader libraries of the FMUs in this process.")
            fresh.state = ProcessState()  # type: ignore[attr-defined]
            holder = sys.modules.setdefault(_STATE_NAME, fresh)
        _STATE = getattr(holder, "state")  # noqa: B009 (set above, untyped)
        _STATE.__dict__.setdefault("once", set())  # a state of another build may lack it
    return _STATE


_STATE: ProcessState | None = None
"""The process's state, once found: it lives as long as the process."""


def pin_library(resources: str | None, model: str) -> bool:
    """Keep this FMU's binary mapped until process exit (Linux).

    The binary is pythonfmu's loader library, or the project's binary in front of it
    (``harness/fmu/c/python_loader.c``), which keeps that library mapped and forwards
    its teardown, ``finalizePythonInterpreter``.

    Unloading pythonfmu's binary while Python runs (an importer's ``dlclose`` after
    fmi2FreeInstance) aborted processes holding several FMUs ("corrupted double-linked
    list"). Re-opening the already loaded library with ``RTLD_NOLOAD | RTLD_NODELETE``
    turns every later ``dlclose`` of it into a no-op; nothing else changes. A pinned
    library's teardown is remembered for :func:`guard_exit`.

    Parameters
    ----------
    resources : str or None
        The instance's resources folder.
    model : str
        Model identifier (the binary's file name).

    Returns
    -------
    bool
        True if the library was pinned.
    """
    if not LINUX or not resources:
        return False
    lib = Path(resources).parent / "binaries" / "linux64" / f"{model}.so"
    if not lib.is_file():
        return False
    try:
        handle = ctypes.CDLL(str(lib), mode=os.RTLD_NOLOAD | os.RTLD_NODELETE)
    except OSError:
        return False
    finalizer = getattr(handle, FINALIZER, None)
    if finalizer is not None:
        state = _shared_state()
        with state.lock:
            address = ctypes.cast(finalizer, ctypes.c_void_p).value
            if address:
                state.finalizers[str(lib)] = address
    return True


def _at_exit(address: int) -> bool:
    """Register the C function at ``address`` (no argument) as an exit handler."""
    register = ctypes.CDLL(None).__cxa_atexit
    register.argtypes = (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)
    register.restype = ctypes.c_int
    return register(address, None, None) == 0


def guard_exit(force: bool = False) -> int:
    """Register the teardown of every pinned loader library as an exit handler.

    In a host that is not Python, again whenever the modules or the libraries changed
    since the last registration (or ``force``): a registration covers exactly the
    extension modules loaded before it. In a Python host, once for each library, which
    is all its static pointer needs. Nothing off Linux.

    Parameters
    ----------
    force : bool
        Register even if nothing changed.

    Returns
    -------
    int
        Number of handlers registered by this call.
    """
    if not LINUX:
        return 0
    state = _shared_state()
    once = state.once
    if not EMBEDDED:
        # Called after every step: without a new library (``once`` only ever holds
        # keys of ``finalizers``) there is nothing to do, and no lock to take.
        if len(once) == len(state.finalizers):
            return 0
        with state.lock:
            fresh = {lib: a for lib, a in state.finalizers.items() if lib not in once}
            once.update(fresh)
            return sum(_at_exit(address) for address in fresh.values())
    if not force and (len(sys.modules), len(state.finalizers)) == state.registered:
        return 0
    with state.lock:
        mark = (len(sys.modules), len(state.finalizers))
        if mark == state.registered and not force:
            return 0
        state.registered = mark
        once.update(state.finalizers)
        return sum(_at_exit(address) for address in state.finalizers.values())


BUILD_RECORD = "capsule_cosim_build.json"
"""The FMU's build record in ``resources/`` (its hashes and the building Python)."""


def add_builder_site_packages(resources: str | None) -> list[str]:
    """Append the site-packages of the Python that built the FMU to ``sys.path``.

    Only in a host that is not Python: its interpreter starts with the default path of
    its libpython, which does not hold the (virtual) environment the FMU was built in.
    Where the running interpreter has the building one's version, each recorded folder
    that exists is added after the host's own (``PYTHONPATH`` and the default path come
    first), with its ``.pth`` files. On another machine the folders do not exist, and
    nothing changes.

    Parameters
    ----------
    resources : str or None
        The instance's resources folder.

    Returns
    -------
    list of str
        The folders added.
    """
    if not EMBEDDED or not resources:
        return []
    try:
        record = json.loads((Path(resources) / BUILD_RECORD).read_text(encoding="utf-8"))
        python = record["python"]
        folders = [str(f) for f in python["site_packages"]]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    if python.get("version") != f"{sys.version_info.major}.{sys.version_info.minor}":
        return []
    added = [f for f in folders if f not in sys.path and Path(f).is_dir()]
    for folder in added:
        site.addsitedir(folder)
    return added


def missing_dependency(component: str, exc: ImportError) -> str | None:
    """One line saying which module an FMU cannot import and what to set.

    Parameters
    ----------
    component : str
        Model identifier.
    exc : ImportError
        The failed import.

    Returns
    -------
    str or None
        The message; None if the module is one of the FMU's own (not the host's to
        provide).
    """
    name = (exc.name or "").partition(".")[0]
    if name.startswith(("components", "_capsule", "capsule", "pythonfmu")):
        return None
    needed = DEPENDENCIES if name in DEPENDENCIES or not name else (name, *DEPENDENCIES)
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    detail = (lines[0] if lines else type(exc).__name__)[:200]
    what = f"cannot import {name} ({detail})" if name else f"an import fails ({detail})"
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    return (
        f"FMU {component}: {what}; set PYTHONPATH to a Python {version} site-packages "
        f"holding {', '.join(needed)}"
    )


def report(message: str) -> None:
    """Write ``message`` as one line on the process's standard error.

    pythonfmu's loader forwards nothing to the FMI logger unless the importer turned
    logging on, so a fatal setup error is also written here.
    """
    if sys.stderr is not None:
        sys.stderr.write(" ".join(message.split()) + "\n")
        sys.stderr.flush()


BUNDLE_DIR = "capsule-cosim-bundle"
"""Folder of ``resources/`` holding the private ``components`` copy (not a module name)."""

_LOAD_LOCK = threading.Lock()
_PRIVATE: dict[str, ModuleType] = {}
"""Bundle folder -> its privately imported ``components.registry``."""


def private_registry(bundle: Path, component: str | None = None) -> ModuleType:
    """Import the ``components`` package found in ``bundle`` under a private alias.

    The host's ``components`` modules (if any) are set aside during the import and put
    back afterwards; the fresh modules are renamed ``_capsule_components_<n>.*`` in
    ``sys.modules``. The result is cached per bundle folder, so every instance of an
    FMU extracted to one folder shares one copy, and a re-extracted FMU gets a fresh one.

    Parameters
    ----------
    bundle : Path
        Folder containing the ``components`` package.
    component : str, optional
        Registry name of the component the FMU runs: its modules are imported in the
        same private import (the registry imports a component's modules on first use,
        which outside this import would resolve to the host's ``components``). None
        imports every component's (a user's Block may import any of them).

    Returns
    -------
    ModuleType
        The private ``components.registry`` module.
    """
    key = str(bundle.resolve())
    with _LOAD_LOCK:
        if key in _PRIVATE:
            return _PRIVATE[key]
        alias = (
            f"_capsule_components_{len(_PRIVATE)}_{hashlib.sha256(key.encode()).hexdigest()[:8]}"
        )

        def ours(name: str) -> bool:
            return name == "components" or name.startswith("components.")

        saved = {n: m for n, m in sys.modules.items() if ours(n)}
        for n in saved:
            del sys.modules[n]
        sys.path.insert(0, key)
        try:
            registry = importlib.import_module("components.registry")
            for name, ctype in registry.COMPONENTS.items():
                if component in (None, name):
                    ctype.load()
        finally:
            sys.path.remove(key)
            fresh = {n: m for n, m in sys.modules.items() if ours(n)}
            for n, m in fresh.items():
                del sys.modules[n]
                sys.modules[alias + n[len("components") :]] = m
            sys.modules.update(saved)
        _PRIVATE[key] = registry
        return registry


def registry_module(resources: str | None, component: str | None = None) -> ModuleType:
    """The registry this adapter uses: the FMU's private copy, or the installed one.

    Parameters
    ----------
    resources : str or None
        The instance's resources folder (given by the FMU loader).

    Returns
    -------
    ModuleType
        A ``components.registry`` module.
    """
    if not __package__ and resources and (Path(resources) / BUNDLE_DIR).is_dir():
        return private_registry(Path(resources) / BUNDLE_DIR, component)
    return importlib.import_module("capsule_cosim.components.registry")
