"""The package's layers import downwards only: nothing at or below the controllers imports the training loop."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_flatland"
#: Packages that the training loop builds on; none of them may import sb3_flatland.training.
LOWER = ("controllers", "sim", "observations", "planning", "nets")


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):  # function-level (lazy) imports count too
        if isinstance(node, ast.ImportFrom) and node.module:
            out.append(node.module)
        elif isinstance(node, ast.Import):
            out.extend(alias.name for alias in node.names)
    return out


@pytest.mark.parametrize("package", LOWER)
def test_no_module_below_the_training_loop_imports_it(package):
    offenders = [f"{p.relative_to(PACKAGE)}: {m}" for p in sorted((PACKAGE / package).rglob("*.py"))
                 for m in _imports(p) if m == "sb3_flatland.training" or m.startswith("sb3_flatland.training.")]
    assert offenders == []
