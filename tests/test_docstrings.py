"""Every public class, function and method of the toolkit's packages has a docstring.

Public: a name without a leading underscore, at module level or in a public class's body
(properties included). Nested functions (closures) are not API and are not checked.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sedc", "comparisons", "classical", "dynamics")


def _undocumented(source: str) -> list[str]:
    """Qualified names of the public classes, functions and methods in ``source`` without a docstring."""
    missing: list[str] = []

    def visit(body: list[ast.stmt], prefix: str) -> None:
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
                if ast.get_docstring(node) is None:
                    missing.append(f"{prefix}{node.name}")
                if isinstance(node, ast.ClassDef):
                    visit(node.body, f"{prefix}{node.name}.")

    visit(ast.parse(source).body, "")
    return missing


def test_the_check_finds_an_undocumented_method_and_passes_a_documented_one() -> None:
    source = (
        "class A:\n    '''doc'''\n    def f(self):\n        return 1\n    def _g(self):\n        return 2\n"
        "def h():\n    '''doc'''\n    def inner():\n        return 3\n    return inner\n"
        "class _Hidden:\n    def f(self):\n        return 4\n"
    )
    assert _undocumented(source) == ["A.f"]


@pytest.mark.parametrize("package", PACKAGES)
def test_every_public_name_has_a_docstring(package: str) -> None:
    missing = [f"{path.relative_to(ROOT).as_posix()}: {name}"
               for path in sorted((ROOT / package).rglob("*.py"))
               for name in _undocumented(path.read_text(encoding="utf-8"))]
    assert not missing, "public names without a docstring:\n" + "\n".join(missing)
