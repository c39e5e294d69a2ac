"""The package's layers hold: each folder imports only what docs/ARCHITECTURE.md allows.

Every ``import reverie...`` and ``from reverie... import`` of a module is read from its source,
at any depth (imports inside functions count), and checked against the table of section 2.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "reverie"
#: folder -> the top-level parts of ``reverie`` it may import (besides itself)
ALLOWED = {
    "envs": {"_shim", "_lazy"},
    "modules": {"_lazy"},
    "losses": {"modules", "_lazy"},
    "transforms": {"modules", "envs", "_shim", "_lazy"},
    # data: demonstrations and sequence sampling, below the loops
    "data": {"envs", "modules", "pipeline", "_shim", "_lazy"},
}
LOOPS = {"dqn", "rig", "dreamer", "tabular", "bc"}
#: the plumbing modules that may reach the loops (lazily): the command and ``reverie eval``
OVER_THE_LOOPS = {"cli.py", "evaluate_run.py"}


def _imports(path: Path) -> list[tuple[int, str]]:
    """``(line, dotted name)`` of every reverie module ``path`` imports."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("reverie")]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "reverie":
                found += [(node.lineno, f"reverie.{a.name}") for a in node.names]
            elif node.module.startswith("reverie."):
                found.append((node.lineno, node.module))
    return found


@pytest.mark.parametrize("folder", sorted(ALLOWED))
def test_a_folder_imports_only_the_layers_below_it(folder):
    bad = []
    for path in sorted((PACKAGE / folder).rglob("*.py")):
        for line, name in _imports(path):
            part = name.split(".")[1]
            if part != folder and part not in ALLOWED[folder]:
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {name}")
    assert not bad, "\n".join(bad)


def test_no_training_loop_imports_another():
    assert {p.stem for p in (PACKAGE / "algos").glob("*.py")} >= LOOPS
    bad = []
    for loop in sorted(LOOPS):
        path = PACKAGE / "algos" / f"{loop}.py"
        for line, name in _imports(path):
            parts = name.split(".")
            if parts[:2] == ["reverie", "algos"] and len(parts) > 2 and parts[2] in LOOPS:
                bad.append(f"algos/{loop}.py:{line} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_run_plumbing_reaches_no_loop_but_from_the_command():
    bad = []
    for path in sorted((PACKAGE / "pipeline").glob("*.py")):
        if path.name in OVER_THE_LOOPS:
            continue
        for line, name in _imports(path):
            if name.split(".")[1] == "algos":
                bad.append(f"pipeline/{path.name}:{line} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_check_sees_an_import_inside_a_function(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from reverie.pipeline.cli import main\n")
    assert _imports(source) == [(2, "reverie.pipeline.cli")]
