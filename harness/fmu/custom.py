"""A user's Block as an FMU: ``capsule-cosim build --component PATH.py:ClassName``.

The class is a :class:`capsule_cosim.components.base.Block` living in any folder, with
its ports (:class:`~capsule_cosim.components.base.Port`) and a frozen parameter
dataclass made of :func:`~capsule_cosim.components.base.parameter` fields, as the
registry's components are. It goes through the same path as those
(:func:`capsule_cosim.harness.fmu.build.build_source`): the same adapter
(``fmus/capsule_fmu_adapter.py``), the same private copy of ``components``, the same
model description (variables, units, display units, ranges of the parameters in
their descriptions, model structure) and the same ``fmpy.validate_fmu`` check. Only
the slave script differs: it names the user's file, which is stored in
``resources/capsule-cosim-block/``, and adds it to the registry its slave sees, with
``fmus/capsule_block_loader.py`` (stored beside the adapter) importing it against the
FMU's private components.

The user's file imports the project as ``from capsule_cosim.components.base import
Block, Port, ...`` (from-imports); the modules of ``capsule_cosim.components`` it
imports are bundled with the registry's. Other imports (numpy, scipy, ...) come from
the importing interpreter, as for every pythonfmu FMU.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import keyword
from collections.abc import Callable
from pathlib import Path

from capsule_cosim.components import registry
from capsule_cosim.components.registry import COMPONENTS, ComponentType
from capsule_cosim.fmus import capsule_block_loader as loader
from capsule_cosim.harness.fmu.build import FmuSource, build_source
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.workspace import SOURCE_ROOT, log_stderr

SCRIPT = '''"""FMU slave script of the user component {name}: the Block {cls} of {file}.

Written by ``capsule-cosim build --component``. Everything but the names is in the
project's adapter and its loader of user Blocks, stored beside this file as
``capsule_fmu_adapter_<hash>.py`` and ``capsule_block_loader_<hash>.py``.
"""

import importlib
import pathlib

_here = pathlib.Path(__file__).resolve().parent
_adapter = importlib.import_module(next(_here.glob("capsule_fmu_adapter_*.py")).stem)
_loader = importlib.import_module(next(_here.glob("capsule_block_loader_*.py")).stem)


class {name}(_adapter.BlockSlave):
    """FMI 2.0 co-simulation slave of the Block {cls} ({file})."""

    component = "{name}"

    def component_registry(self):
        """The FMU's private registry with {cls} added as {name}."""
        registry = _adapter.registry_module(self.resources)
        folder = pathlib.Path(self.resources)
        return _loader.with_block(registry, "{name}", "{member}:{cls}", folder)
'''
"""The slave script of a user's component (the counterpart of ``fmus/capsule_*_fmu.py``)."""


def parse_component(text: str) -> tuple[Path, str]:
    """Split ``PATH.py:ClassName`` into the file and the class name.

    Raises
    ------
    UserError
        If the text has no ``:ClassName``, the file is not a ``.py`` or does not exist.
    """
    path, sep, cls = text.rpartition(":")
    if not sep or not path.endswith(".py") or not cls.isidentifier():
        raise UserError(f"--component {text}: expected PATH.py:ClassName")
    file = Path(path)
    if not file.is_file():
        raise UserError(f"file {file}: no such file")
    return file, cls


def check_name(name: str, origin: str | None = None) -> str:
    """A model identifier for a user's component: an ASCII Python identifier (so also the
    C identifier FMI 2.0 asks of ``modelIdentifier``, the binary's name), not a registry
    name. ``origin`` names where the name came from when ``--name`` did not give it (the
    class name, its default)."""
    where = origin or f"--name {name}"
    if not (name.isascii() and name.isidentifier()) or keyword.iskeyword(name):
        raise UserError(
            f"{where}: the model name must be an ASCII identifier "
            "(letters, digits and _, not starting with a digit)"
        )
    if name in COMPONENTS:
        hint = "give the FMU another name" + (" with --name" if origin else "")
        raise UserError(f"{where}: {name} is a built-in component; {hint}")
    return name


def load_block(path: Path, class_name: str, name: str) -> ComponentType:
    """Import the user's class here, as the FMU will, and check it can be instantiated.

    Parameters
    ----------
    path : Path
        The user's ``.py`` file.
    class_name : str
        The Block subclass in it.
    name : str
        Model name.

    Returns
    -------
    ComponentType
        Its registry entry.

    Raises
    ------
    UserError
        One line naming the file and what is wrong: a syntax or import error, no such
        class, not a Block, no frozen parameter dataclass, defaults that fail, or bad
        ports.
    """
    try:
        module = loader.import_block_module(path, registry)
    except SyntaxError as exc:
        raise UserError(f"file {path}: line {exc.lineno}: {exc.msg}") from None
    except SystemExit as exc:  # sys.exit() at import would end the command, silently
        raise UserError(
            f"file {path}: import exits (SystemExit: {exc.code!r}); a component's module "
            "must not exit when imported"
        ) from None
    except Exception as exc:
        raise UserError(f"file {path}: import fails: {type(exc).__name__}: {exc}") from None
    if not hasattr(module, class_name):
        raise UserError(f"file {path}: no class {class_name}")
    try:
        ctype = ComponentType.from_block(getattr(module, class_name), name)
    except TypeError as exc:
        raise UserError(f"file {path}: {exc}") from None
    ports = [*ctype.block.INPUTS, *ctype.block.OUTPUTS]
    names = [p.name for p in ports] + [f.name for f in ctype.fmi_parameters()]
    for p in ports:
        if not p.name.isidentifier():
            raise UserError(f"file {path}: {class_name}: port {p.name!r} is not an identifier")
        if p.kind not in ("Real", "Integer"):
            raise UserError(f"file {path}: {class_name}: port {p.name}: kind {p.kind!r}")
        if names.count(p.name) > 1:
            raise UserError(f"file {path}: {class_name}: name {p.name!r} is used twice")
    try:
        ctype.make()
    except Exception as exc:
        raise UserError(
            f"file {path}: {class_name} with its default parameters fails: "
            f"{type(exc).__name__}: {exc}"
        ) from None
    return ctype


def _imported_components(path: Path) -> tuple[str, ...]:
    """Modules of ``capsule_cosim.components`` the file imports, as paths under components/."""
    prefix = loader.PUBLIC_PACKAGE
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        names: list[str] = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
            if node.module == prefix:
                names = [f"{prefix}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for n in names:
            if n.startswith(prefix + "."):
                rel = n[len(prefix) + 1 :].replace(".", "/")
                folder = SOURCE_ROOT / "components" / rel
                found.add(f"{rel}/__init__" if folder.is_dir() else rel)
    return tuple(sorted(found))


def block_source(path: Path, class_name: str, name: str) -> FmuSource:
    """The :class:`FmuSource` of a user's Block: a generated slave script and the user's file."""
    member = f"{loader.BLOCK_DIR}/{path.name}"
    script = SCRIPT.format(name=name, cls=class_name, file=path.name, member=member)
    code = Path(loader.__file__).read_bytes()
    stem = f"capsule_block_loader_{hashlib.sha256(code).hexdigest()[:12]}"
    return FmuSource(
        name=name,
        script=f"capsule_block_{name}",
        script_text=script.encode(),
        entries=("registry", *_imported_components(path)),
        resources=tuple(sorted({(member, path.read_bytes()), (f"{stem}.py", code)})),
    )


def build_component(
    component: str,
    name: str | None = None,
    dest: Path | None = None,
    force: bool = False,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Build the FMU ``dest/<name>.fmu`` of a user's Block ``PATH.py:ClassName``.

    Parameters
    ----------
    component : str
        ``PATH.py:ClassName``.
    name : str, optional
        Model identifier (default: the class name).
    dest : Path, optional
        Output folder (default: the current folder).
    force : bool
        Rebuild even when an up-to-date FMU exists.
    log : callable, optional
        Receives a note for each parameter field the FMU does not expose (a ``bool`` or
        ``str``: FMI parameters here are Real or Integer), which keeps its default
        (default: standard error).

    Returns
    -------
    Path
        The FMU, validated with 0 problems by ``fmpy.validation.validate_fmu``.
    """
    path, class_name = parse_component(component)
    if name is None:
        name = check_name(class_name, f"class {class_name} (the model name without --name)")
    else:
        name = check_name(name)
    ctype = load_block(path, class_name, name)
    exposed = {f.name for f in ctype.fmi_parameters()}
    for f in dataclasses.fields(ctype.params):
        if f.metadata.get("fmi", True) and f.name not in exposed:
            kind = getattr(f.type, "__name__", f.type)
            (log or log_stderr)(
                f"note: {class_name}.{f.name} ({kind}) is not an FMU parameter (only float and "
                "int fields are); it keeps its default"
            )
    return build_source(block_source(path, class_name, name), Path(dest or "."), force=force)
