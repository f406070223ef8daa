"""The README's and docs/'s Python examples run as written and print what the page shows below them; their commands
name scripts, options and make targets that exist. Doc checks (marked ``doc``): the suite's summary counts them apart
from the tests of behaviour."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: (page, code, the output the page shows for it: the ```text block right after it, None if it has none)
BLOCKS = [(page.relative_to(ROOT), m.group(1), m.group(2)) for page in PAGES
          for m in re.finditer(r"```python\n(.*?)```(?:\n+Output:\n+```text\n(.*?)```)?", page.read_text(), flags=re.S)]
pytestmark = pytest.mark.doc


def _commands(text: str) -> list[str]:
    """Shell commands of a page: the lines of its bash blocks (continuations joined, comments dropped) and inline
    code spans that run a script or make."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #", 1)[0].strip()
            if line and not line.startswith("#"):
                out.append(line)
    out += [span for span in re.findall(r"`([^`\n]+)`", text) if re.match(r"(\S*python3? )?scripts/\w+\.py|make \w", span)]
    return out


COMMANDS = sorted({(str(page.relative_to(ROOT)), cmd) for page in PAGES for cmd in _commands(page.read_text())})


def test_readme_is_a_front_page_and_docs_exist():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines; the reference belongs in docs/"
    for name in ("simulator", "controllers", "views", "networks", "training", "evaluation", "results", "benchmark"):
        assert (ROOT / "docs" / f"{name}.md").is_file(), name
    assert len(BLOCKS) >= 2 and len(COMMANDS) >= 20


def test_relative_links_and_images_exist():
    missing = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#\s]+)[^)]*\)", page.read_text()):
            if not re.match(r"[a-z]+://", target) and not (page.parent / target).exists():
                missing.append(f"{page.relative_to(ROOT)}: {target}")
    assert missing == []


@pytest.mark.parametrize("index", range(len(BLOCKS)), ids=[f"{p}-{i}" for i, (p, _, _) in enumerate(BLOCKS)])
def test_python_example_prints_what_the_page_shows(index, tmp_path, monkeypatch, capsys):
    page, block, shown = BLOCKS[index]
    assert shown is not None, f"{page}: example {index} has no 'Output:' block after it"
    monkeypatch.chdir(tmp_path)
    exec(compile(block, f"{page} example {index}", "exec"), {"__name__": "readme_example"})
    assert capsys.readouterr().out == shown


@lru_cache(maxsize=None)
def _script_options(script: str) -> frozenset:
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--help"], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert res.returncode == 0, f"{script} --help: {res.stderr[-500:]}"
    return frozenset(re.findall(r"--[a-z][a-z0-9-]*", res.stdout))


@lru_cache(maxsize=None)
def _make_targets() -> frozenset:
    return frozenset(re.findall(r"^([a-z][\w-]*):", (ROOT / "Makefile").read_text(), flags=re.M))


@pytest.mark.parametrize("page, command", COMMANDS)
def test_command_names_real_scripts_options_and_targets(page, command):
    words = shlex.split(command)
    if words[0] == "make":
        assert set(words[1:2]) <= _make_targets(), f"{page}: no make target {words[1]!r}"
        return
    script = next((w for w in words if re.fullmatch(r"scripts/\w+\.py", w)), None)
    if script is None:
        return  # another tool (pip, optuna-dashboard, ...)
    name = script.split("/", 1)[1]
    assert (ROOT / script).is_file(), f"{page}: {script} does not exist"
    used = {w.split("=", 1)[0] for w in words if w.startswith("--")}
    unknown = sorted(used - _script_options(name))
    assert unknown == [], f"{page}: {script} has no option {', '.join(unknown)} (in: {command})"
