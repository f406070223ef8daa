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


def listed(layout: str) -> set[str]:
    """Module paths relative to the package: the ``NAME.py`` of a top-level entry (indented by two), and the ``NAME.py``
    named in a package's entry (``NAME/`` indented by two, with its continuation lines)."""
    out, folder = set(), None
    for line in layout.splitlines():
        m = re.match(r"^  (\S+)", line)
        if m:  # a new entry of the package
            name = m.group(1)
            folder = name.rstrip("/") if name.endswith("/") else None
            if name.endswith(".py"):
                out.add(name)
                continue
        elif not line.startswith("   "):  # an entry outside the package
            folder = None
        if folder:
            out.update(f"{folder}/{module}" for module in re.findall(r"\b(\w+\.py)\b", line))
    return out


def test_every_module_is_listed_and_every_listed_module_exists():
    modules = {str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if p.name != "__init__.py"}
    found = listed(_layout())
    assert sorted(modules - found) == [], "modules missing from the README's layout"
    assert sorted(found - modules) == [], "the README's layout lists modules that do not exist"


def test_the_parse_reads_packages_and_their_continuation_lines():
    layout = "pkg/\n  a.py       x\n  sub/       b.py, c.py\n             d.py (e.py is inside)\nother/     f.py\n"
    assert listed(layout) == {"a.py", "sub/b.py", "sub/c.py", "sub/d.py", "sub/e.py"}
