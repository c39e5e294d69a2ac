"""No function in ``reverie/`` is longer than 150 lines (issue 17, item 7).

A function's length runs from its ``def`` (its decorators included) to its last line, nested
functions and docstring included, as ``ast`` reads them from the source.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "reverie"
LIMIT = 150


def _lengths(path: Path) -> list[tuple[str, int]]:
    """``(qualified name, lines)`` of every function and method in ``path``."""
    found = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = f"{prefix}{getattr(child, 'name', '')}"
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([child.lineno, *(d.lineno for d in child.decorator_list)])
                found.append((name, child.end_lineno - first + 1))
                visit(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(path.read_text()), "")
    return found


def test_the_length_check_measures_functions(tmp_path):
    lines = ["class A:", "    @staticmethod", "    def outer():", "        def inner():"]
    source = "\n".join([*lines, "            pass", "", "        return inner", ""])
    path = tmp_path / "probe.py"
    path.write_text(source)
    assert _lengths(path) == [("A.outer", 6), ("A.outer.inner", 2)]


def test_no_function_in_the_package_is_over_150_lines():
    long = [
        f"{path.relative_to(PACKAGE.parent)}::{name} ({n} lines)"
        for path in sorted(PACKAGE.rglob("*.py"))
        for name, n in _lengths(path)
        if n > LIMIT
    ]
    assert not long, "over 150 lines: " + ", ".join(long)
