"""The import graph runs downward only: each layer imports nothing from the layers above.

Layers, bottom to top: ``components`` (pure models), ``fmus`` (adapters), then the
harness's ``master``, ``ssp``, ``fmu``, ``workspace``, ``scenarios``, ``run``, the
tools (``paper``, ``analysis``, ``bench``, ``link``, ``robustness``, ``sweep``) and ``cli`` at
the top.
Every ``import`` statement of every module is read (also those inside functions), and
the models import neither FMI library (pythonfmu, fmpy).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = "capsule_cosim"

# A part may import only the parts listed for it (besides itself and outside packages).
ALLOWED: dict[str, set[str]] = {
    "harness": set(),
    "components": set(),
    "fmus": {"components"},
    "harness.master": {"components"},
    "harness.ssp": {"harness.master", "components"},
    "harness.workspace": {"harness.master", "components"},
    "harness.fmu": {"harness.master", "harness.ssp", "harness.workspace", "components", "fmus"},
    "harness.scenarios": {
        "harness.master",
        "harness.ssp",
        "harness.fmu",
        "harness.workspace",
        "components",
    },
    "harness.run": {
        "harness.master",
        "harness.ssp",
        "harness.scenarios",
        "harness.workspace",
        "components",
    },
}
TOOLS = (
    "harness.paper",
    "harness.analysis",
    "harness.bench",
    "harness.link",
    "harness.robustness",
    "harness.sweep",
)
BELOW_TOOLS = {"components", "fmus", *ALLOWED}
for _tool in TOOLS:
    ALLOWED[_tool] = BELOW_TOOLS | set(TOOLS) - {_tool}
ALLOWED["harness.cli"] = BELOW_TOOLS | set(TOOLS)

# Outside packages a part may not import: the models are pure Python, no FMI
# (docs/architecture.md); pythonfmu and fmpy belong to the adapters and the harness.
FORBIDDEN: dict[str, set[str]] = {"components": {"pythonfmu", "fmpy"}}


def _part(module: str) -> str:
    """The layer of a dotted module name inside the package (``harness.x`` or a top folder)."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "harness" and len(parts) > 1 else parts[0]


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, imported module inside the package) of every import in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    package = module.rsplit(".", 1)[0] if path.name != "__init__.py" else module
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                names = [".".join([*base, node.module] if node.module else base)]
            else:
                names = [node.module or ""]
            # ``from pkg import sub``: the module imported is pkg.sub when sub is a module.
            names = [
                f"{n}.{a.name}" if _is_module(f"{n}.{a.name}") else n
                for n in names
                for a in node.names
            ]
        else:
            continue
        for name in names:
            if name.startswith(PKG + "."):
                out.append((node.lineno, name[len(PKG) + 1 :]))
            elif node.__class__ is ast.ImportFrom and getattr(node, "level", 0):
                out.append((node.lineno, name))
    return out


def _outside_imports(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in ``path`` of a package other
    than this one."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names = [node.module]
        else:
            continue
        out += [(node.lineno, top) for n in names if (top := n.split(".")[0]) != PKG]
    return out


def _is_module(dotted: str) -> bool:
    """Is ``dotted`` (``capsule_cosim.x.y`` or a relative-resolved ``x.y``) a module or package?"""
    parts = dotted.split(".")
    if parts[0] == PKG:
        parts = parts[1:]
    path = ROOT.joinpath(*parts)
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _modules() -> list[tuple[Path, str]]:
    found = []
    for top in ("components", "fmus", "harness"):
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found.append((path, ".".join(parts)))
    return found


def test_harness_holds_only_subpackages() -> None:
    loose = sorted(p.name for p in (ROOT / "harness").glob("*.py") if p.name != "__init__.py")
    assert loose == []


@pytest.mark.parametrize(("path", "module"), _modules(), ids=lambda v: str(v))
def test_imports_run_downward(path: Path, module: str) -> None:
    """Each module's imports stay within its own part or the parts below it."""
    mine = _part(module)
    assert mine in ALLOWED, f"{module}: part {mine} has no place in the layer table"
    bad = [
        f"{path.relative_to(ROOT)}:{line}: {mine} imports {target}"
        for line, target in _imports(path, module)
        if _part(target) != mine and _part(target) not in ALLOWED[mine]
    ]
    bad += [
        f"{path.relative_to(ROOT)}:{line}: {mine} imports {name}"
        for line, name in _outside_imports(path)
        if name in FORBIDDEN.get(mine, set())
    ]
    assert bad == []


def test_no_module_is_over_600_lines() -> None:
    long = [
        f"{p.relative_to(ROOT)}: {n}"
        for p, _ in _modules()
        if (n := len(p.read_text().splitlines())) > 600
    ]
    assert long == []


def test_a_command_module_offers_only_its_parser_and_its_main() -> None:
    """A subcommand module parses and calls the library (docs/architecture.md): what a
    command writes is the library's, so nothing but ``add_arguments`` and ``main`` is
    public there (its private helpers format and check the options)."""
    from capsule_cosim.harness.cli.main import SUBCOMMANDS

    extra = []
    for module, _ in SUBCOMMANDS.values():
        tree = ast.parse(
            (ROOT / f"{module.removeprefix(PKG + '.').replace('.', '/')}.py").read_text()
        )
        extra += [
            f"{module}.{node.name}"
            for node in tree.body
            if isinstance(node, ast.FunctionDef | ast.ClassDef)
            and not node.name.startswith("_")
            and node.name not in ("add_arguments", "main")
        ]
    assert extra == []


@pytest.mark.parametrize(
    "component, absent",
    [
        ("Imu", ("osqp", "daqp", "filterpy", "scipy")),
        ("CapsulePlant", ("osqp", "daqp", "filterpy")),
    ],
)
def test_a_component_imports_only_its_own_dependencies(component: str, absent: tuple) -> None:
    """The registry imports a component's module on first use: an FMU of the IMU does
    not pay for the MPC's solver or the EKF's library."""
    code = (
        "import sys\n"
        "from capsule_cosim.components.registry import COMPONENTS\n"
        f"COMPONENTS[{component!r}].make()\n"
        f"print(' '.join(m for m in {absent!r} if m in sys.modules))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == ""
