"""The README's layout section lists every module of the package (and no module that is gone)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sb3_flatland"


def _layout() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```\n(.*?)```", section, flags=re.S).group(1)


def _listed() -> set[str]:
    """Module paths relative to the package, as the layout's indentation nests them."""
    out, folder = set(), None
    for line in _layout().splitlines():
        m = re.match(r"^( *)(\S+)", line)
        if not m:
            continue
        indent, name = len(m.group(1)), m.group(2)
        if indent == 2:
            folder = name.rstrip("/") if name.endswith("/") else None
            if name.endswith(".py"):
                out.add(name)
        elif indent == 4 and folder and name.endswith(".py"):
            out.add(f"{folder}/{name}")
    return out


def test_every_module_is_listed_and_every_listed_module_exists():
    modules = {str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if p.name != "__init__.py"}
    listed = _listed()
    assert sorted(modules - listed) == [], "modules missing from the README's layout"
    assert sorted(listed - modules) == [], "the README's layout lists modules that do not exist"
