"""Import a user's Block into an FMU's private ``components`` (user components only).

An FMU built by ``capsule-cosim build --component PATH.py:ClassName`` stores the user's
file under ``resources/capsule-cosim-block/`` and this module beside the adapter as
``resources/capsule_block_loader_<hash>.py``; its slave script extends the registry the
adapter's :class:`BlockSlave` uses with the user's class (:func:`with_block`). From the
source tree (``capsule_cosim.fmus.capsule_block_loader``) the same functions import the
file against the installed ``capsule_cosim.components``, to check it before a build.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import threading
from pathlib import Path
from types import ModuleType

BLOCK_DIR = "capsule-cosim-block"
"""Folder of ``resources/`` holding a user's Block module (not a module name)."""

PUBLIC_PACKAGE = "capsule_cosim.components"
"""The name a user's Block module imports the project's components by."""

_LOCK = threading.Lock()


def package_name(registry: ModuleType) -> str:
    """The ``sys.modules`` name of the package holding ``registry`` (private alias or public)."""
    for name, module in list(sys.modules.items()):
        if module is registry and name.endswith(".registry"):
            return name[: -len(".registry")]
    raise LookupError("the components registry is not in sys.modules")


def _public(name: str) -> bool:
    return name == PUBLIC_PACKAGE or name.startswith(PUBLIC_PACKAGE + ".")


def import_block_module(path: Path, registry: ModuleType) -> ModuleType:
    """Import a user's Block module with ``capsule_cosim.components`` bound to ``registry``'s copy.

    Inside an FMU, ``from capsule_cosim.components.X import ...`` must reach the FMU's
    private copy (``private_registry`` of the host module), not what the host has installed,
    so the Block and its parameters belong to the registry that builds them. During the
    import the private modules stand in ``sys.modules`` under their public names; the
    host's entries are put back afterwards, and modules the user's file imported first
    join the private alias. Imported once per path, content and registry.

    Parameters
    ----------
    path : Path
        The user's ``.py`` file.
    registry : ModuleType
        The ``components.registry`` the Block must belong to.

    Returns
    -------
    ModuleType
        The module, registered as ``_capsule_block_<hash>``.
    """
    package = package_name(registry)
    digest = hashlib.sha256(f"{path.resolve()}|{package}|".encode() + path.read_bytes())
    key = f"_capsule_block_{digest.hexdigest()[:12]}"
    with _LOCK:
        if key in sys.modules:
            return sys.modules[key]
        private = package != PUBLIC_PACKAGE
        saved = {n: m for n, m in sys.modules.items() if _public(n)}
        if private:
            for n in saved:
                del sys.modules[n]
            for n, m in list(sys.modules.items()):
                if n == package or n.startswith(package + "."):
                    sys.modules[PUBLIC_PACKAGE + n[len(package) :]] = m
        spec = importlib.util.spec_from_file_location(key, path)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[key]
            raise
        finally:
            if private:
                for n in [n for n in sys.modules if _public(n)]:
                    sys.modules.setdefault(package + n[len(PUBLIC_PACKAGE) :], sys.modules.pop(n))
                sys.modules.update(saved)
        return module


def with_block(registry: ModuleType, name: str, source: str, folder: Path) -> ModuleType:
    """``registry`` with the user's Block ``source`` (``"<file in folder>:<Class>"``) as ``name``.

    Returns a module like ``registry`` whose ``COMPONENTS`` also holds ``name``, the
    entry ``ComponentType.from_block`` makes of the class.
    """
    file, _, cls_name = source.rpartition(":")
    module = import_block_module(folder / file, registry)
    if not hasattr(module, cls_name):
        raise TypeError(f"{folder / file} has no class {cls_name}")
    ctype = registry.ComponentType.from_block(getattr(module, cls_name), name)
    extended = ModuleType(registry.__name__, registry.__doc__)
    extended.__dict__.update({k: v for k, v in vars(registry).items() if not k.startswith("__")})
    extended.COMPONENTS = {**registry.COMPONENTS, name: ctype}  # type: ignore[attr-defined]
    return extended
