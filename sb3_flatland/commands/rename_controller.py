"""Rename a registered controller in committed results, when its name passes to another controller.

Example (how the paper's agent became ``maze_paper`` when the plan-reading agent shipped as ``maze``)::

    python scripts/rename_controller.py maze maze_paper results/maze_agent.csv results/maze_agent.md

The name is renamed where it stands as a controller name in a spec (``maze``, ``maze@shield``,
``mcts(2,10,0.9):maze``; not in paths such as ``results/maze/routing.zip`` or ``maze_routing.zip``):

- in a records CSV, in the ``controller`` column only (every other byte of the file is kept);
- in a report (``.md``), on the lines a script wrote from the records: table rows, the ``Names:`` /
  ``Combinations:`` line, the ``# Evaluation:`` heading and the ``- command:`` line (prose is left as it is).

Each file is rewritten atomically; ``results/RENAMES.md`` gains a row with the revision and the command. The numbers do
not change: ``tests/test_results.py`` re-plays renamed rows under the new name.
"""

from __future__ import annotations

import csv
import io
import os
import re
from pathlib import Path

from sb3_flatland.cli import ArgumentParser, command_line, fail
from sb3_flatland.registry import controller_names

#: The report lines a script wrote from its records.
REPORT_LINE = re.compile(r"^(\||# Evaluation:|Names:|Combinations:|- command:)")


def name_pattern(old: str) -> re.Pattern:
    """``old`` standing as a controller name: not part of a longer name or of a path."""
    return re.compile(rf"(?<![\w/.\-]){re.escape(old)}(?![\w/.\-])")


def rename_records(text: str, old: str, new: str) -> tuple[str, int]:
    """(the records CSV ``text`` with ``old`` renamed in its controller column, rows changed)."""
    pattern = name_pattern(old)
    lines = text.splitlines(keepends=True)
    header = next(csv.reader([lines[0]])) if lines else []
    if "controller" not in header:
        raise ValueError("not a records file: no controller column")
    col = header.index("controller")
    out, n = [lines[0]], 0
    for line in lines[1:]:
        row = next(csv.reader([line]))
        renamed = pattern.sub(new, row[col])
        if renamed != row[col]:
            row[col] = renamed
            buf = io.StringIO()
            csv.writer(buf, lineterminator=line[len(line.rstrip("\r\n")):] or "\n").writerow(row)
            line, n = buf.getvalue(), n + 1
        out.append(line)
    return "".join(out), n


def rename_report(text: str, old: str, new: str) -> tuple[str, int]:
    """(the report ``text`` with ``old`` renamed on its script-written lines, lines changed)."""
    pattern = name_pattern(old)
    out, n = [], 0
    for line in text.splitlines(keepends=True):
        if REPORT_LINE.match(line):
            renamed = pattern.sub(new, line)
            n += renamed != line
            line = renamed
        out.append(line)
    return "".join(out), n


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="rename_controller.py", description="Rename a controller in committed results.")
    parser.add_argument("old", help="the name the results use")
    parser.add_argument("new", help="the name it has now (a registered controller)")
    parser.add_argument("files", nargs="+", help="records (.csv) and reports (.md) to rewrite")
    parser.add_argument("--log", default="results/RENAMES.md", help="the log of renames (default results/RENAMES.md)")
    args = parser.parse_args(argv)

    from sb3_flatland.reporting import git_revision

    if args.new not in controller_names():
        fail(parser.prog, f"{args.new!r} is not a registered controller; known: {', '.join(controller_names())}")
    paths = [Path(f) for f in args.files]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing or any(p.suffix not in (".csv", ".md") for p in paths):
        fail(parser.prog, f"give existing .csv records and .md reports: {', '.join(missing) or 'other suffix'}")
    changed = {}
    for p in paths:
        with p.open(newline="") as f:  # the records' line endings (csv writes \r\n) are kept
            text = f.read()
        try:
            new_text, n = (rename_records if p.suffix == ".csv" else rename_report)(text, args.old, args.new)
        except ValueError as exc:
            fail(parser.prog, f"{p}: {exc}")
        changed[p] = (new_text, n)
    for p, (new_text, n) in changed.items():
        tmp = p.with_name(p.name + ".tmp")
        with tmp.open("w", newline="") as f:
            f.write(new_text)
        os.replace(tmp, p)
        print(f"{p}: {n} {'rows' if p.suffix == '.csv' else 'lines'} renamed")
    log = Path(args.log)
    row = (f"| `{args.old}` | `{args.new}` | {', '.join(f'`{p}`' for p in paths)} | `{git_revision()}` | "
           f"`{command_line('rename_controller.py', argv)}` |\n")
    if not log.is_file():
        log.write_text("# Renamed controllers in the committed results\n\nOne row per rename: the name the records "
                       "used, the controller's name now, the files renamed, the revision the rename ran at (the rows' "
                       "own revisions are those of the runs that made them) and its command.\n\n"
                       "| old name | new name | files | revision | command |\n|---|---|---|---|---|\n")
    with log.open("a") as f:
        f.write(row)
    return 0
