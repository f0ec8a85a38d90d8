"""Build every component as an FMI 2.0 co-simulation FMU, deterministically and incrementally.

Archive layout (``<Model>.fmu``)::

    modelDescription.xml                       from BlockSlave.to_xml (the shipped code)
    binaries/linux64/<Model>.so                 loads libpython if needed, then (python_loader)
    binaries/linux64/libpythonfmu-export.so     pythonfmu's loader (alone as <Model>.so without cc)
    binaries/win64/<Model>.dll                 pythonfmu's loader
    resources/slavemodule.txt                  "<script>_<fmu hash>"
    resources/<script>_<fmu hash>.py           the adapter script (fmus/<script>.py)
    resources/capsule_fmu_adapter_<bundle hash>.py   fmus/capsule_fmu_adapter.py
    resources/capsule_fmu_host_<bundle hash>.py      fmus/capsule_fmu_host.py (process glue)
    resources/capsule_fmu_description_<bundle hash>.py fmus/capsule_fmu_description.py (description encodings)
    resources/capsule-cosim-bundle/components/...    the components package and its data
    resources/capsule-cosim-block/<file>.py    a user's Block (user components only), and
    resources/capsule_block_loader_<hash>.py   fmus/capsule_block_loader.py, which imports it
    resources/pythonfmu/*.py                   pythonfmu's Python side
    resources/capsule_cosim_build.json         hashes of every source (rebuild check), the building Python
    resources/capsule_cosim_variables.txt      GUID and variables of modelDescription.xml, which
                                               the linux64 binary checks each call against

Module names inside the FMU carry content hashes, and ``components`` is imported as
a private alias per extracted FMU (:func:`fmus.capsule_fmu_host.private_registry`),
so FMUs loaded together never pick up each other's (possibly different) copy.
Same sources, C compiler and Python give a byte-identical archive (sorted entries,
fixed timestamps and permissions, GUID derived from the content; the binary and the
build record name the building Python's libpython and site-packages); an FMU is rebuilt
only when the hash of all these differs from the one stored in the existing archive.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import json
import sys
import sysconfig
import tempfile
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from xml.dom import minidom
from xml.etree.ElementTree import tostring

import pythonfmu
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from capsule_cosim.fmus.capsule_fmu_host import BUILD_RECORD
from capsule_cosim.harness.fmu import python_loader
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.ssp.archive import atomic_zip, write_member
from capsule_cosim.harness.workspace import SOURCE_ROOT

BUILDER_VERSION = "2"
BUNDLE_DIR = "capsule-cosim-bundle"
MANIFEST = f"resources/{BUILD_RECORD}"
VARIABLES = f"resources/{python_loader.VARIABLE_TABLE}"
GLUE = ("capsule_fmu_adapter", "capsule_fmu_host", "capsule_fmu_description")
"""Modules of ``fmus/`` shared by every FMU, stored as ``resources/<module>_<bundle hash>.py``."""

SCRIPTS: dict[str, str] = {
    "CapsulePlant": "capsule_plant_fmu",
    "CurrentDriver": "capsule_driver_fmu",
    "Imu": "capsule_imu_fmu",
    "Camera": "capsule_camera_fmu",
    "Ekf": "capsule_ekf_fmu",
    "CameraOnlyEstimator": "capsule_camera_only_fmu",
    "MpcController": "capsule_mpc_fmu",
    "OnOffController": "capsule_onoff_fmu",
    "LabviewLink": "capsule_link_fmu",
}
"""Registry name (FMU model identifier) -> adapter script in ``fmus/`` (unique stems)."""


@dataclass(frozen=True)
class FmuSource:
    """What one FMU is built from, besides the adapter, the components and pythonfmu.

    A registry component (:func:`builtin_source`) and a user's Block
    (:func:`capsule_cosim.harness.fmu.custom.block_source`) differ only in these fields,
    so both go through :func:`build_source`: the same adapter, bundle, model
    description and validation.

    Attributes
    ----------
    name : str
        Model identifier, also the slave class name in the script.
    script : str
        Module stem of the slave script (unique among the project's FMUs).
    script_text : bytes
        The slave script.
    entries : tuple of str
        Modules of ``components`` whose import closure is bundled.
    resources : tuple of (str, bytes)
        Further files under ``resources/`` (a user's Block module), sorted by name.
    """

    name: str
    script: str
    script_text: bytes
    entries: tuple[str, ...] = ("registry",)
    resources: tuple[tuple[str, bytes], ...] = ()


def builtin_source(name: str, source_root: Path = SOURCE_ROOT) -> FmuSource:
    """The :class:`FmuSource` of the registry component ``name`` (script in ``fmus/``)."""
    if name not in SCRIPTS:
        raise KeyError(f"no FMU adapter script for component {name!r}")
    script = SCRIPTS[name]
    return FmuSource(name, script, (source_root / "fmus" / f"{script}.py").read_bytes())


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _runtime_modules(package: Path, entry: str = "registry") -> set[Path]:
    """Modules of ``package`` that ``entry`` imports, directly or not (relative imports).

    The components use relative imports among themselves, so the closure of the
    registry is what an FMU runs; the FE pipeline (``magnetics/``) and the pure-Python
    reference loop stay out of the bundle.
    """
    seen: set[Path] = set()
    todo = [package / f"{entry}.py"]
    while todo:
        path = todo.pop()
        if path in seen or not path.is_file():
            continue
        seen.add(path)
        if path.name != "__init__.py":
            todo.append(path.with_name("__init__.py"))
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom) or node.level == 0:
                continue
            base = path.parent
            for _ in range(node.level - 1):
                base = base.parent
            target = base.joinpath(*node.module.split(".")) if node.module else base
            if node.module is None:
                todo.extend(base / f"{alias.name}.py" for alias in node.names)
            elif target.is_dir():
                todo.append(target / "__init__.py")
                todo.extend(target / f"{alias.name}.py" for alias in node.names)
            else:
                todo.append(target.with_suffix(".py"))
    return seen


def _component_files(source_root: Path, entries: Iterable[str] = ("registry",)) -> list[Path]:
    """Files of the components package shipped in an FMU (runtime modules and data), sorted."""
    root = source_root / "components"
    files = set((root / "data").glob("*.csv"))
    for entry in entries:
        files |= _runtime_modules(root, entry)
    return sorted(files, key=lambda p: p.relative_to(source_root).as_posix())


def _pythonfmu_files() -> tuple[list[Path], dict[str, Path]]:
    """pythonfmu's Python modules and loader binaries (arch folder/suffix -> file)."""
    here = Path(pythonfmu.__file__).parent
    py = sorted(here.glob("*.py"))
    bins: dict[str, Path] = {}
    src = here / "resources" / "binaries"
    for f in sorted(src.rglob("*")):
        if f.is_file() and f.suffix in (".so", ".dll", ".dylib"):
            bins[f"{f.parent.relative_to(src).as_posix()}/{f.suffix}"] = f
    return py, bins


def source_hashes(source: FmuSource, source_root: Path = SOURCE_ROOT) -> dict[str, object]:
    """Content hashes deciding whether the FMU of ``source`` must be rebuilt.

    Parameters
    ----------
    source : FmuSource
        What the FMU is built from.
    source_root : Path
        Tree holding ``components/`` and ``fmus/``.

    Returns
    -------
    dict
        ``bundle`` (adapter and glue + components + pythonfmu, 12 hex), ``fmu`` (bundle + script
        + builder, 12 hex) and ``files`` (relative path -> sha256).
    """
    files: dict[str, str] = {}
    for glue in GLUE:
        files[f"fmus/{glue}.py"] = _sha((source_root / "fmus" / f"{glue}.py").read_bytes())
    for f in _component_files(source_root, source.entries):
        files[f.relative_to(source_root).as_posix()] = _sha(f.read_bytes())
    py, bins = _pythonfmu_files()
    for f in py:
        files[f"pythonfmu/{f.name}"] = _sha(f.read_bytes())
    for key, f in bins.items():
        files[f"pythonfmu/binaries/{key}"] = _sha(f.read_bytes())
    bundle = _sha(json.dumps(files, sort_keys=True).encode())[:12]
    files[f"fmus/{source.script}.py"] = _sha(source.script_text)
    files["binaries/linux64 loader"] = python_loader.identity() or "pythonfmu's alone"
    files["python site-packages"] = json.dumps(builder_python())
    for member, data in source.resources:
        files[f"resources/{member}"] = _sha(data)
    fmu = _sha(json.dumps([BUILDER_VERSION, bundle, files], sort_keys=True).encode())[:12]
    return {"bundle": bundle, "fmu": fmu, "files": files}


def builder_python() -> dict[str, object]:
    """The building interpreter's version and site-packages folders (the build record).

    An FMU run by a host that is not Python adds these folders to its interpreter's path
    after the host's own (:func:`fmus.capsule_fmu_host.add_builder_site_packages`), so a
    C host on the machine that built the FMU needs no ``PYTHONPATH``.
    """
    paths = sysconfig.get_paths()
    folders = list(dict.fromkeys(paths[k] for k in ("purelib", "platlib")))
    return {
        "version": f"{sys.version_info.major}.{sys.version_info.minor}",
        "site_packages": folders,
    }


def _stage(
    source: FmuSource, source_root: Path, stage: Path, hashes: dict[str, object]
) -> dict[str, bytes]:
    """Write the resources of the FMU of ``source`` into ``stage`` and return archive entries."""
    entries: dict[str, bytes] = {}
    name = source.name
    module = f"{source.script}_{hashes['fmu']}"
    entries["resources/slavemodule.txt"] = module.encode()
    entries[f"resources/{module}.py"] = source.script_text
    for member, data in source.resources:
        entries[f"resources/{member}"] = data
    for glue in GLUE:
        entries[f"resources/{glue}_{hashes['bundle']}.py"] = (
            source_root / "fmus" / f"{glue}.py"
        ).read_bytes()
    for f in _component_files(source_root, source.entries):
        rel = f.relative_to(source_root).as_posix()
        entries[f"resources/{BUNDLE_DIR}/{rel}"] = f.read_bytes()
    py, bins = _pythonfmu_files()
    for f in py:
        entries[f"resources/pythonfmu/{f.name}"] = f.read_bytes()
    loader = python_loader.loader_binary()
    if loader is None and python_loader.identity() is not None:
        # the compiler failed on the binary: build again next time, when it may not
        hashes = {**hashes, "fmu": f"{hashes['fmu']} without its binary"}
    for key, f in bins.items():
        arch, suffix = key.rsplit("/", 1)
        if arch == "linux64" and loader is not None:
            entries[f"binaries/{arch}/{python_loader.PYTHONFMU_LOADER}"] = f.read_bytes()
            entries[f"binaries/{arch}/{name}{suffix}"] = loader
        else:
            entries[f"binaries/{arch}/{name}{suffix}"] = f.read_bytes()
    manifest = {"model": name, "builder": BUILDER_VERSION, "python": builder_python(), **hashes}
    entries[MANIFEST] = (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode()
    for arcname, data in entries.items():
        if arcname.startswith("resources/"):
            target = stage / arcname
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
    return entries


def _model_description(name: str, resources: Path, module: str) -> bytes:
    """Instantiate the staged slave as the FMU would and serialise its ``to_xml``.

    The staged modules are removed from ``sys.modules`` afterwards (the stage folder
    is deleted), so a later load of the FMU imports its own extracted copy.
    """
    before = set(sys.modules)
    sys.path.insert(0, str(resources))
    try:
        mod = importlib.import_module(module)
        slave = getattr(mod, name)(instance_name="build", resources=str(resources))
        xml = slave.to_xml()
    finally:
        sys.path.remove(str(resources))
        for added in set(sys.modules) - before:
            if added == module or added.startswith(
                (
                    "capsule_fmu_adapter_",
                    "capsule_fmu_host_",
                    "capsule_fmu_description_",
                    "capsule_block_loader_",
                    "_capsule_components_",
                    "_capsule_block_",
                )
            ):
                del sys.modules[added]
    pretty = minidom.parseString(tostring(xml, encoding="utf-8")).toprettyxml(
        indent="  ", encoding="UTF-8"
    )
    return pretty


def _write_zip(path: Path, entries: dict[str, bytes]) -> None:
    """Deterministic archive: sorted names, fixed time stamps, permissions, compression."""
    with atomic_zip(path) as zf:
        for arcname in sorted(entries):
            mode = 0o755 if arcname.startswith("binaries/") else 0o644
            write_member(zf, arcname, entries[arcname], mode=mode)


def stored_hash(fmu: Path) -> str | None:
    """The ``fmu`` hash recorded in an existing archive, or None."""
    try:
        with zipfile.ZipFile(fmu) as zf:
            return str(json.loads(zf.read(MANIFEST))["fmu"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def build_source(
    source: FmuSource, dest: Path, source_root: Path = SOURCE_ROOT, force: bool = False
) -> Path:
    """Build ``dest/<name>.fmu`` from ``source`` unless an up-to-date one exists.

    The staged slave is instantiated as an importer would (its ``to_xml`` is the model
    description, from which the variable table of the binary is written) and the archive
    is checked with ``fmpy.validate_fmu``.

    Parameters
    ----------
    source : FmuSource
        What the FMU is built from.
    dest : Path
        Output folder.
    source_root : Path
        Tree holding ``components/`` and ``fmus/``.
    force : bool
        Rebuild even when the stored hash matches.

    Returns
    -------
    Path
        The archive.

    Raises
    ------
    UserError
        If the slave cannot be instantiated or FMPy finds problems (one line each).
    """
    name = source.name
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / f"{name}.fmu"
    hashes = source_hashes(source, source_root)
    if not force and target.exists() and stored_hash(target) == hashes["fmu"]:
        return target
    with tempfile.TemporaryDirectory(prefix="capsule_fmu_") as tmp:
        stage = Path(tmp)
        entries = _stage(source, source_root, stage, hashes)
        module = entries["resources/slavemodule.txt"].decode()
        try:
            xml = _model_description(name, stage / "resources", module)
        except Exception as exc:
            raise UserError(f"FMU {name}: {type(exc).__name__}: {exc}") from None
        entries["modelDescription.xml"] = xml
        (stage / "modelDescription.xml").write_bytes(xml)
        described = read_model_description(str(stage / "modelDescription.xml"), validate=False)
        entries[VARIABLES] = python_loader.variable_table(described)
    _write_zip(target, entries)
    problems = validate_fmu(str(target))
    if problems:
        target.unlink()
        raise UserError(
            f"FMU {name}: fmpy.validate_fmu finds {len(problems)} problem(s):\n  "
            + "\n  ".join(" ".join(str(p).split()) for p in problems)
        )
    return target


def build_fmu(name: str, dest: Path, source_root: Path = SOURCE_ROOT, force: bool = False) -> Path:
    """Build the FMU ``dest/<name>.fmu`` of a registry component (:func:`build_source`).

    Parameters
    ----------
    name : str
        Registry name (model identifier).
    dest : Path
        Output folder.
    source_root : Path
        Tree holding ``components/`` and ``fmus/``.
    force : bool
        Rebuild even when the stored hash matches.

    Returns
    -------
    Path
        The archive.
    """
    return build_source(builtin_source(name, source_root), dest, source_root, force)


def build_fmus(
    dest: Path = Path("fmus"),
    names: Iterable[str] | None = None,
    force: bool = False,
    source_root: Path = SOURCE_ROOT,
) -> dict[str, Path]:
    """Build the FMUs of the registry components (only those whose sources changed).

    Parameters
    ----------
    dest : Path
        Output folder (the built ``.fmu`` files are not committed).
    names : iterable of str, optional
        Registry names; default all eight.
    force : bool
        Rebuild all requested FMUs.
    source_root : Path
        Tree holding ``components/`` and ``fmus/`` (default: this repository).

    Returns
    -------
    dict
        Registry name -> archive path.
    """
    selected = list(SCRIPTS) if names is None else list(names)
    return {n: build_fmu(n, Path(dest), source_root, force) for n in selected}
