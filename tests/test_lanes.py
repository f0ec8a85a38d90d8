"""The Makefile's lanes: ``make test-fast`` (``-m "not slow"``) runs a part of
``make test`` (``-m "not fea and not long"``), so every test marked ``long`` or ``fea``
is marked ``slow`` too."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def _marks(node: ast.expr) -> set[str]:
    """The ``pytest.mark.NAME`` names in a decorator or a ``pytestmark`` value."""
    found = set()
    for sub in ast.walk(node):
        if (
            isinstance(sub, ast.Attribute)
            and isinstance(sub.value, ast.Attribute)
            and sub.value.attr == "mark"
        ):
            found.add(sub.attr)
    return found


def marked_tests() -> dict[str, set[str]]:
    """``file::test`` -> its marks (its own and its module's ``pytestmark``)."""
    out = {}
    for path in sorted(TESTS.glob("test_*.py")):
        tree = ast.parse(path.read_text())
        module: set[str] = set()
        for node in tree.body:
            if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets
            ):
                module |= _marks(node.value)
        functions = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
        for cls in (n for n in tree.body if isinstance(n, ast.ClassDef)):
            functions += [n for n in cls.body if isinstance(n, ast.FunctionDef)]
        for fn in functions:
            if fn.name.startswith("test"):
                own = set().union(*(_marks(d) for d in fn.decorator_list))
                out[f"{path.name}::{fn.name}"] = module | own
    return out


def test_every_long_or_fea_test_is_also_slow() -> None:
    tests = marked_tests()
    assert len(tests) > 400  # the scan found the suite
    heavy = {name for name, marks in tests.items() if marks & {"long", "fea"}}
    assert len(heavy) >= 10
    assert sorted(n for n in heavy if "slow" not in tests[n]) == []
