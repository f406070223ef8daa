"""The package's layers import downwards only, as the README's layout section orders them.

Every module of ``sb3_flatland`` belongs to one layer (:data:`LAYERS`, lowest first) and may import modules of its
own layer or of a lower one, at module level or inside a function alike. ``controllers/`` reach each other by name
only through :mod:`sb3_flatland.registry`, which sits above them, imported at module level (no import inside a
function reaches a registry). Imports under ``if TYPE_CHECKING:`` are annotations, not dependencies, and are not
counted.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_flatland"

#: The layers, lowest first: a module may import its own layer and the layers before it.
LAYERS: list[tuple[str, ...]] = [
    ("errors",),
    ("levels", "parallel"),
    ("sim",),
    ("reporting", "specs", "observations", "planning", "models"),
    ("views", "nets"),
    ("controllers",),
    ("registry",),
    ("evaluation",),
    ("rendering",),
    ("envs",),
    ("training",),
    ("tuning", "analysis"),
    ("cli",),
    ("commands",),
]
RANK = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}
#: Modules that hold a registry of names; reaching one from inside a function hides a loop.
REGISTRIES = ("sb3_flatland.registry", "sb3_flatland.views", "sb3_flatland.models")


def _unit(module: str) -> str | None:
    """The layer unit of an ``sb3_flatland`` module name (its first component below the package)."""
    parts = module.split(".")
    if parts[0] != "sb3_flatland":
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(tree: ast.AST, in_function: bool = False) -> list[tuple[str, bool, int]]:
    """``(module, inside a function?, line)`` of every import below ``tree``, TYPE_CHECKING blocks left out."""
    out = []
    for node in ast.iter_child_nodes(tree):
        if _is_type_checking(node):
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, in_function, node.lineno))
        elif isinstance(node, ast.Import):
            out.extend((alias.name, in_function, node.lineno) for alias in node.names)
        out.extend(_imports(node, in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))))
    return out


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def _unit_of_path(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0].removesuffix(".py")


def test_every_module_has_a_layer():
    units = {_unit_of_path(p) for p in _modules()}
    assert sorted(units - set(RANK)) == []


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    own = RANK[_unit_of_path(path)]
    offenders = []
    for module, _, line in _imports(ast.parse(path.read_text())):
        unit = _unit(module)
        if unit is None or unit == "__init__":
            continue
        if RANK.get(unit, len(LAYERS)) > own:
            offenders.append(f"line {line}: {module}")
    assert offenders == []


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_registry_is_reached_from_inside_a_function(path):
    offenders = [f"line {line}: {module}" for module, in_function, line in _imports(ast.parse(path.read_text()))
                 if in_function and module.startswith(REGISTRIES)]
    assert offenders == []


def test_the_check_catches_an_upward_import(tmp_path):
    """An import of the training loop from inside a function of the simulator is found."""
    tree = ast.parse("def f():\n    from sb3_flatland.training.bc import new_model\n")
    (module, in_function, _), = _imports(tree)
    assert (module, in_function) == ("sb3_flatland.training.bc", True)
    assert RANK[_unit(module)] > RANK["sim"]
    guarded = ast.parse("if TYPE_CHECKING:\n    from sb3_flatland.training import bc\n")
    assert _imports(guarded) == []
