"""The package's layers import downwards only, as the README's layout section orders them.

Every module of ``sb3_flatland`` belongs to one layer (:data:`LAYERS`, lowest first) and may import modules of its
own layer (freely: ``controllers/guarded.py`` imports ``controllers/conflict_aware.py``) or of a lower one, at module
level or inside a function alike. A controller spec *name* becomes a controller only in :mod:`sb3_flatland.registry`,
which sits above the controllers, imported at module level (no import inside a function reaches a registry). Imports
under ``if TYPE_CHECKING:`` are annotations, not dependencies, and are not counted.

Every way of importing counts: ``import`` and ``from ... import`` (a name imported from a package counts as its
submodule: ``from sb3_flatland import envs``), relative imports (``from ..envs import base``, resolved against the
module's package), ``importlib.import_module("sb3_flatland....")`` and ``__import__`` with a literal name, and
entry-point strings ``"sb3_flatland.MODULE:NAME"`` (what ``importlib`` is later handed). A module may name a module of
a higher layer only by an entry-point string, and only where :data:`NAMED_ABOVE` says so and why.
"""

from __future__ import annotations

import ast
import re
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
#: Upward references by entry-point string that the design keeps: (module, the unit it names) -> why.
NAMED_ABOVE = {
    ("views.py", "envs"): "the views table names the gymnasium env class serving each view, imported on first use "
                          "(the envs drive partner controllers, which read the table)",
}
#: An entry point naming a module of the package: ``sb3_flatland.envs.routing:RoutingView``.
ENTRY_POINT = re.compile(r"sb3_flatland(?:\.\w+)+:\w+")


def _unit(module: str) -> str | None:
    """The layer unit of an ``sb3_flatland`` module name (its first component below the package)."""
    parts = module.split(".")
    if parts[0] != "sb3_flatland":
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _resolve(name: str, level: int, package: str) -> str:
    """A relative module name (``level`` leading dots, ``name`` after them) as absolute, from ``package``."""
    parts = package.split(".")
    base = ".".join(parts[:len(parts) - (level - 1)])
    return f"{base}.{name}" if name else base


def _absolute(node: ast.ImportFrom, package: str) -> list[str]:
    """The modules a ``from ... import`` reaches: its module, or for a package's names (``from . import x``,
    ``from sb3_flatland import x``) each name as a submodule. ``package``: the importing module's package."""
    module = _resolve(node.module or "", node.level, package) if node.level else (node.module or "")
    if module == "sb3_flatland" or (node.level and not node.module):
        return [f"{module}.{alias.name}" for alias in node.names]
    return [module]


def _named(node: ast.Call) -> str | None:
    """The module a call ``importlib.import_module("...")`` / ``import_module("...")`` / ``__import__("...")`` names
    by a literal (a relative one resolved against a literal ``package=``)."""
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
    if name not in ("import_module", "__import__") or not node.args:
        return None
    arg = node.args[0]
    if not (isinstance(arg, ast.Constant) and isinstance(arg.value, str)):
        return None
    if not arg.value.startswith("."):
        return arg.value
    package = next((k.value.value for k in node.keywords if k.arg == "package" and isinstance(k.value, ast.Constant)),
                   None)
    level = len(arg.value) - len(arg.value.lstrip("."))
    return _resolve(arg.value[level:], level, package) if package else None


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring constants below ``tree`` (a docstring naming a module is prose, not a reference)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def _imports(tree: ast.AST, in_function: bool = False, package: str = "sb3_flatland",
             _skip: set[int] | None = None) -> list[tuple[str, bool, int]]:
    """``(module, inside a function?, line)`` of every import below ``tree`` (every kind: see the module docstring),
    TYPE_CHECKING blocks left out; an entry-point string gives its module with ``:NAME`` kept, to tell it apart.
    ``package``: the package of the module ``tree`` is, for relative imports."""
    skip = _docstrings(tree) if _skip is None else _skip
    out = []
    for node in ast.iter_child_nodes(tree):
        if _is_type_checking(node):
            continue
        if isinstance(node, ast.ImportFrom):
            out.extend((m, in_function, node.lineno) for m in _absolute(node, package))
        elif isinstance(node, ast.Import):
            out.extend((alias.name, in_function, node.lineno) for alias in node.names)
        elif isinstance(node, ast.Call) and _named(node):
            out.append((_named(node), in_function, node.lineno))
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip
              and ENTRY_POINT.fullmatch(node.value)):
            out.append((node.value, in_function, node.lineno))
        out.extend(_imports(node, in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)), package,
                            skip))
    return out


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def _unit_of_path(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0].removesuffix(".py")


def _module_imports(path: Path) -> list[tuple[str, bool, int]]:
    """The imports of one module of the package, its relative imports resolved against its package."""
    package = ".".join(path.relative_to(PACKAGE.parent).parts[:-1])
    return _imports(ast.parse(path.read_text()), package=package)


def test_every_module_has_a_layer():
    units = {_unit_of_path(p) for p in _modules()}
    assert sorted(units - set(RANK)) == []


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    own = RANK[_unit_of_path(path)]
    offenders = []
    for module, _, line in _module_imports(path):
        unit = _unit(module.split(":")[0])
        if unit is None or unit == "__init__":
            continue
        if RANK.get(unit, len(LAYERS)) > own and not (":" in module and (path.name, unit) in NAMED_ABOVE):
            offenders.append(f"line {line}: {module}")
    assert offenders == []


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_registry_is_reached_from_inside_a_function(path):
    offenders = [f"line {line}: {module}" for module, in_function, line in _module_imports(path)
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


def test_the_check_sees_relative_importlib_and_entry_point_imports():
    """Every other way of reaching a module is seen, resolved to the module it reaches."""
    tree = ast.parse(
        "from . import shield\n"
        "from ..envs import routing\n"
        "from .. import registry\n"
        "from sb3_flatland import training\n"
        "import importlib\n"
        "def f():\n"
        "    importlib.import_module('sb3_flatland.tuning.study')\n"
        "    __import__('sb3_flatland.cli')\n"
        "    importlib.import_module('..commands', package='sb3_flatland.sim')\n"
        "ENV = 'sb3_flatland.envs.dispatch:DispatchView'\n"
        "class C:\n"
        "    'A docstring naming sb3_flatland.envs.base:DecisionView is prose.'\n")
    found = _imports(tree, package="sb3_flatland.sim")
    assert found == [
        ("sb3_flatland.sim.shield", False, 1), ("sb3_flatland.envs", False, 2),
        ("sb3_flatland.registry", False, 3), ("sb3_flatland.training", False, 4), ("importlib", False, 5),
        ("sb3_flatland.tuning.study", True, 7), ("sb3_flatland.cli", True, 8), ("sb3_flatland.commands", True, 9),
        ("sb3_flatland.envs.dispatch:DispatchView", False, 10)]
    # From the simulator, every one of them but its own shield reaches a higher layer.
    assert [m for m, _, _ in found if _unit(m.split(":")[0]) not in (None, "sim")
            and RANK[_unit(m.split(":")[0])] <= RANK["sim"]] == []


def test_the_upward_names_allowed_are_the_ones_in_use():
    """Every entry of NAMED_ABOVE is an entry-point string of that module naming that unit (none is left stale)."""
    used = {(p.name, _unit(m.split(":")[0])) for p in _modules() for m, _, _ in _module_imports(p) if ":" in m}
    assert set(NAMED_ABOVE) <= used
    assert ("views.py", "envs") in used  # views.py names the env classes: sb3_flatland.envs.routing:RoutingView, ...
