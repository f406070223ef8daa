"""Every number in the results tables is the aggregate of its per-episode records.

Recomputed from the CSVs here, independently of the code that wrote the tables: the mean with numpy, the 95%
bootstrap interval with a percentile bootstrap written here (:func:`percentile_bootstrap`: the seeded resampling the
tables state, checked against :func:`sb3_flatland.reporting.bootstrap_ci`), each compared at the precision the table
shows, sign included.

- ``results/*.md`` written by ``scripts/evaluate.py``, ``compare.py``, ``ablation.py`` and ``expert_robustness.py``
  are read by their layout (the records, names and seeds each file states).
- Tables composed by hand in ``docs/results.md`` and the README say where their numbers come from in an HTML comment
  just above them (grammar in :func:`_annotation`): ``records:`` (recomputed from the records), ``rows of:`` (each row
  a row of a checked results table) or ``numbers from:`` (each number on its row's line of a file a script wrote, for
  numbers that are not episode aggregates: training logs, timings; see :func:`_check_annotated`).
- Results tables that are not episode aggregates are listed in ``NOT_FROM_RECORDS`` with what they come from.
"""

from __future__ import annotations

import itertools
import math
import re
from decimal import ROUND_HALF_UP, Decimal
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from sb3_flatland.evaluation import read_records
from sb3_flatland.reporting import EXTRA_METRICS, SUMMARY_METRICS, bootstrap_ci

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
pytestmark = pytest.mark.doc
LABEL_TO_METRIC = {label: m for m, label in {**EXTRA_METRICS, **SUMMARY_METRICS}.items()}
NUMBER = r"-?\d+(?:\.\d+)?"
#: A number of a cell, with its interval where it has one: ``0.84 [0.78, 0.90]`` or ``0.84``.
TOKEN = re.compile(rf"({NUMBER}) \[({NUMBER}), ({NUMBER})\]|(?<![\w.])({NUMBER})(?![\w.])")

#: Results tables that are not aggregates of episode records, and what writes them.
NOT_FROM_RECORDS = {
    "action_distribution.md": "scripts/action_distribution.py: decision counts of one policy",
    "information_probe_heldout.md": "scripts/information_probe.py: held-out label accuracy of the probe's MLPs, and "
                                    "the share of a gap between roll-out means (information_probe.md, checked)",
    "information_probe_rescheduler_heldout.md": "scripts/information_probe.py: held-out label accuracy of the probe's "
                                                "MLPs, and the share of a gap between roll-out means "
                                                "(information_probe_rescheduler.md, checked)",
    "maze_speeds_heldout.md": "scripts/information_probe.py: held-out label accuracy of the shipped maze's students "
                              "(maze_speeds.md, checked)",
    "RENAMES.md": "scripts/rename_controller.py: the log of controllers renamed in the committed results",
    "flatland_runner.md": "scripts/flatland_check.py: our evaluation against Flatland's PolicyRunner, episode by episode",
    "mutation.md": "scripts/mutation.py: mutmut's counts of killed and surviving mutants per module",
    "plan_admissibility.md": "scripts/plan_admissibility.py: means of a planner's masked moves per episode",
    "told_scale.md": "scripts/plan_admissibility.py: means of a planner's masked moves per episode",
    "rescheduler_scale.md": "scripts/plan_admissibility.py: means of a planner's masked moves per episode",
    "joint_probe.md": "scripts/joint_probe.py: label accuracy and the probe runs' own validation",
    "sections.md": "scripts/plot_sections.py: the section model of one map",
    "speed_impact.md": "scripts/speed_analysis.py: timetables of the speed profiles",
    "training_curves.md": "scripts/plot_training.py: the runs' validation logs (evaluations.npz)",
    "training_curves_success.md": "scripts/plot_training.py: the runs' validation logs (evaluations.npz)",
}


@dataclass
class Table:
    path: Path
    line: int  # 1-based line of the header
    header: list[str]
    rows: list[list[str]]
    before: str  # the text between the previous table (or the file's start) and this one
    heading: str = ""  # the nearest markdown heading above
    checked: int = field(default=0)

    def where(self, i: int | None = None) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line + (2 + i if i is not None else 0)}"


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def md_tables(path: Path) -> list[Table]:
    lines = path.read_text().splitlines()
    out, i, start, heading = [], 0, 0, ""
    while i < len(lines):
        if lines[i].startswith("#"):
            heading = lines[i].lstrip("#").strip()
        if lines[i].startswith("|") and i + 1 < len(lines) and re.match(r"\|\s*-", lines[i + 1]):
            j = i + 2
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            out.append(Table(path, i + 1, _cells(lines[i]), [_cells(r) for r in lines[i + 2:j]],
                             "\n".join(lines[start:i]), heading))
            start = i = j
            continue
        i += 1
    return out


@lru_cache(maxsize=None)
def _records(path: str) -> tuple[dict, ...]:
    return tuple(read_records(ROOT / path))


def _episodes(records: tuple[str, ...], controller: str, level: str, seeds: range) -> list[dict]:
    rows = [r for p in records for r in _records(p)
            if r["controller"] == controller and str(r["level"]) == level and r["seed"] in seeds]
    assert len({r["seed"] for r in rows}) == len(rows), f"{controller} level {level}: a seed twice in {records}"
    return sorted(rows, key=lambda r: r["seed"])


def _decimals(text: str) -> int:
    return len(text.split(".", 1)[1]) if "." in text else 0


def _same(shown: str, value: float) -> bool:
    """``shown`` is ``value`` at the precision it shows, sign included (a zero may be shown for a tiny negative)."""
    return f"{value:.{_decimals(shown)}f}" == shown or (float(shown) == 0 and abs(value) < 10 ** -_decimals(shown) / 2)


def percentile_bootstrap(values: list[float], n_boot: int = 2000, seed: int = 0, level: float = 0.95
                         ) -> tuple[float, float, float]:
    """(mean, low, high): the plain percentile bootstrap of the mean the tables state, written here apart from
    :func:`sb3_flatland.reporting.bootstrap_ci`: ``n_boot`` resamples of the finite values (in the given order) drawn
    as ``numpy.random.default_rng(seed).integers(0, n, (n_boot, n))``, and the (1 - level) / 2 and (1 + level) / 2
    percentiles of their means."""
    x = np.array([v for v in values if not math.isnan(v)], dtype=np.float64)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    if x.size == 1:
        return float(x[0]), float(x[0]), float(x[0])
    draws = np.random.default_rng(seed).integers(0, x.size, size=(n_boot, x.size))
    means = np.array([x[row].sum() / x.size for row in draws])
    lo, hi = np.percentile(means, [50 * (1 - level), 50 * (1 + level)])
    return float(x.sum() / x.size), float(lo), float(hi)


def _check_cell(table: Table, i: int, cell: str, episodes: list[dict], metrics: list[str], what: str) -> None:
    """The numbers of ``cell`` are, in order, the metrics' means over ``episodes`` (with their interval where the cell
    shows one ``[lo, hi]``)."""
    assert episodes, f"{table.where(i)}: no records for {what}"
    if cell == "n/a":  # a metric the records do not have (a column older records files lack)
        assert all(math.isnan(float(r.get(m, math.nan))) for r in episodes for m in metrics), f"{table.where(i)}: n/a"
        table.checked += 1
        return
    numbers = [tuple(g for g in m.groups() if g is not None) for m in TOKEN.finditer(cell.replace("*", ""))]
    # A cell shows the metrics' first ones (``0.367`` under a column of success and deadlock), at least one.
    assert 1 <= len(numbers) <= len(metrics), f"{table.where(i)}: cell {cell!r} has {len(numbers)} numbers for {metrics}"
    for shown, metric in zip(numbers, metrics):
        values = [float(r[metric]) for r in episodes if not math.isnan(float(r.get(metric, math.nan)))]
        mean = float(np.mean(values))
        assert _same(shown[0], mean), f"{table.where(i)}: {what} {metric} shows {shown[0]}, records give {mean:.4f}"
        if len(shown) == 3:
            _, lo, hi = percentile_bootstrap([float(r[metric]) for r in episodes])
            assert _same(shown[1], lo) and _same(shown[2], hi), \
                f"{table.where(i)}: {what} {metric} CI [{shown[1]}, {shown[2]}], records give [{lo:.4f}, {hi:.4f}]"
        table.checked += 1


def _seeds(text: str, default: range = range(50)) -> range:
    m = re.search(r"seeds (\d+)-(\d+)", text)
    return range(int(m.group(1)), int(m.group(2)) + 1) if m else default


def _names(text: str) -> dict[str, str]:
    """``{display name: spec}`` of a results file's ``Names:`` / ``Combinations:`` line."""
    m = re.search(r"^(?:Names|Combinations): (.*)$", text, flags=re.M)
    if not m:
        return {}
    return dict(re.fullmatch(r"(.*) = `(.*)`", part.strip().rstrip(".")).groups() for part in m.group(1).split("; "))


def _records_named(text: str, path: Path) -> tuple[str, ...]:
    m = re.search(r"Records: (.*?)\.\s*$", text, flags=re.M)
    if m:
        return tuple(re.findall(r"`([^`]+\.csv)`", m.group(1)))
    own = path.with_suffix(".csv")
    return (str(own.relative_to(ROOT)),) if own.is_file() else ()


def _level_of(header: str) -> str | None:
    """The level a column header names: ``level 3`` or ``L3`` -> ``3``, ``level 3-fractional`` -> ``3-fractional``
    (a level with a speed profile, as its records name it)."""
    m = re.fullmatch(r"(?:level |L)(\d+(?:-[a-z]+)?)", header)
    return m.group(1) if m else None


# ----------------------------------------------------------------------------------------- results/*.md
def check_results_table(table: Table, text: str) -> None:
    """A table of ``results/*.md`` by its layout: evaluate.py's (level, controller, episodes, metrics), the pivot of
    compare.py / ablation.py (controller x levels under a metric heading), compare.py's paired differences or
    expert_robustness.py's."""
    records = _records_named(text, table.path)
    assert records, f"{table.where()}: no records file named and no {table.path.with_suffix('.csv').name}"
    seeds = _seeds(text.split("\n", 1)[0] + "\n" + table.before)
    h = table.header
    if h[:3] == ["level", "controller", "episodes"]:
        for i, row in enumerate(table.rows):
            eps = _episodes(records, row[1], row[0], seeds)
            assert int(row[2]) == len(eps), f"{table.where(i)}: {row[2]} episodes shown, {len(eps)} in the records"
            for col, cell in zip(h[3:], row[3:]):
                _check_cell(table, i, cell, eps, [LABEL_TO_METRIC[col]], f"{row[1]} level {row[0]}")
    elif h[0] == "controller" and all(_level_of(c) for c in h[1:]):
        metric = LABEL_TO_METRIC[table.heading]
        names = _names(text)
        for i, row in enumerate(table.rows):
            spec = names.get(row[0], row[0])
            for col, cell in zip(h[1:], row[1:]):
                if cell != "–":
                    _check_cell(table, i, cell, _episodes(records, spec, _level_of(col), seeds), [metric],
                                f"{spec} level {_level_of(col)}")
    elif h[:5] == ["controller", "foreign answers", "level", "epsilon", "episodes"]:
        mode, layers = re.search(r"\((\w+), layers (\w+)", text).groups()
        for i, row in enumerate(table.rows):
            c, kinds, level, eps = row[:4]
            spec = c if float(eps) == 0 else (f"perturbed({eps},{mode},{layers}):{c}" if kinds == "all"
                                              else f"perturbed({eps},{mode},{layers},{kinds}):{c}")
            episodes = _episodes(records, spec, level, seeds)
            assert int(row[4]) == len(episodes), f"{table.where(i)}: episodes"
            for col, cell in zip(h[5:], row[5:]):
                _check_cell(table, i, cell, episodes, [LABEL_TO_METRIC[col]], f"{spec} level {level}")
    elif h[0] == "difference" and all(_level_of(c) for c in h[1:]):
        # compare.py --paired: "A − B" per level as "mean ± standard error (seeds)", recomputed here by seed.
        metric = LABEL_TO_METRIC[table.heading.split(": ", 1)[1]]
        names = _names(text)
        for i, row in enumerate(table.rows):
            a, b = (names.get(x, x) for x in row[0].split(" − "))
            for col, cell in zip(h[1:], row[1:]):
                if cell == "–":
                    continue
                level = _level_of(col)
                shown = re.fullmatch(r"([+-]\d+\.\d+) ± (\d+\.\d+|nan) \((\d+)\)", cell)
                assert shown, f"{table.where(i)}: cell {cell!r} is not 'mean ± se (n)'"
                mine, theirs = ({r["seed"]: float(r[metric]) for r in _episodes(records, c, level, seeds)} for c in (a, b))
                d = np.array([mine[k] - theirs[k] for k in sorted(mine.keys() & theirs.keys())])
                assert int(shown.group(3)) == len(d) > 0, f"{table.where(i)}: {cell}: {len(d)} seeds paired"
                mean, se = float(d.mean()), float(np.std(d, ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
                assert _same(shown.group(1).lstrip("+"), mean), f"{table.where(i)}: {a} − {b} level {level} shows " \
                    f"{shown.group(1)}, records give {mean:+.4f}"
                assert shown.group(2) == "nan" if math.isnan(se) else _same(shown.group(2), se), \
                    f"{table.where(i)}: {a} − {b} level {level} standard error {shown.group(2)}, records give {se:.4f}"
                table.checked += 1
    else:
        pytest.fail(f"{table.where()}: a results table of no known layout: {h}")


RESULT_FILES = sorted(p for p in RESULTS.glob("*.md") if p.name not in NOT_FROM_RECORDS)


@pytest.mark.parametrize("path", RESULT_FILES, ids=[p.name for p in RESULT_FILES])
def test_results_tables_are_their_records(path):
    text = path.read_text()
    tables = md_tables(path)
    assert tables, f"{path.name}: no table (list it in NOT_FROM_RECORDS if it is not from records)"
    for table in tables:
        check_results_table(table, text)
        assert table.checked > 0, table.where()


def test_tables_not_from_records_exist_and_have_tables():
    for name in NOT_FROM_RECORDS:
        assert md_tables(RESULTS / name), name


# ------------------------------------------------------------------------- docs/results.md and the README
def _annotation(table: Table) -> dict[str, str]:
    """The HTML comment just above a hand-composed table, as ``{key: value}``. Keys:

    - ``records: A.csv B.csv`` (recomputed), with ``rows: SPEC; SPEC; -; ...`` (one per body row, ``-``: not from the
      records, then the row must hold no number), ``cells: METRIC[/METRIC...]`` (the numbers of each level column,
      in order), optionally ``columns: -; TEMPLATE METRICS; ...`` (one per column, ``-`` a label; a template with
      ``{row}`` for the row's spec, the level read from the row's ``level`` column, ``2 / 3 / 4`` giving one number
      per level, or from ``level: N``) and ``seeds: A-B`` (default 0-49);
    - ``rows of: results/X.md`` (every row is a row of that file's tables);
    - ``numbers from: PATH [PATH ...]`` (every number stands on its row's line of those files, with its sign: a line
      whose first table cell is the row's key, or its column's, see :func:`_keyed_lines`), optionally with
      ``keys: KEY; KEY; ...`` (one per body row: the first cell of its lines in those files, where the row's own first
      cell is not), or with one ``cites: PATH#KEY & PATH#KEY ...`` line per body row where a row's numbers stand on
      several lines or files (see :func:`_cited_lines`): every number of the row, its first cell's included, stands
      on one of the lines it cites, with its sign; ``quotes: COLUMN[; COLUMN]`` names columns that quote another text
      (the paper), whose numbers are not checked.
    """
    m = re.search(r"<!--(.*?)-->\s*$", table.before, flags=re.S)
    assert m, f"{table.where()}: a table with numbers and no comment above it saying where they come from"
    out = {}
    for part in m.group(1).strip().splitlines():
        key, _, value = part.partition(":")
        key = key.strip()
        # ``cites:`` is given once per body row, in order: its lines are kept, one per row.
        out[key] = out[key] + "\n" + value.strip() if key == "cites" and key in out else value.strip()
    return out


def _rounded(text: str, decimals: int) -> set[str]:
    """A decimal number as written, rounded to ``decimals``: half to even as Python formats its float, and half up as
    by hand (0.205: 0.20 and 0.21)."""
    half_up = Decimal(text).quantize(Decimal(1).scaleb(-decimals), rounding=ROUND_HALF_UP)
    return {f"{float(text):.{decimals}f}", str(half_up)}


def _shown_in(number: str, source: set[str]) -> bool:
    """``number`` is one of ``source``'s, or one of them rounded to its precision (0.41 for 0.412), sign included."""
    return number in source or any(
        _decimals(s) > _decimals(number) and number in _rounded(s, _decimals(number)) for s in source)


#: A number standing alone in a text (not part of a word, a version or a range such as 0-49), with its sign.
LONE_NUMBER = rf"(?<![\w.]){NUMBER}(?![\w.])"

def _plain(text: str) -> str:
    return re.sub(r"[`*]", "", text).strip()


def _keyed_lines(paths: list[str]) -> dict[str, list[set[str]]]:
    """The numbers of each table line of ``paths`` by its first cell: ``{first cell: [numbers of one line, ...]}``."""
    out: dict[str, list[set[str]]] = {}
    for p in paths:
        for line in (ROOT / p).read_text().splitlines():
            if line.startswith("|"):
                cells = _cells(line)
                out.setdefault(_plain(cells[0]), []).append(set(re.findall(LONE_NUMBER, " | ".join(cells[1:]))))
    return out


def _numbers(text: str) -> list[str]:
    """The numbers of a text as a hand-written table shows them (20k: 20000; 51,200: 51200), with their signs."""
    text = re.sub(r"(\d+)k\b", r"\g<1>000", text)
    text = re.sub(r"(?<=\d),(?=\d{3}\b)", "", text)
    return re.findall(LONE_NUMBER, text.replace(",", " "))


def _cited_lines(cite: str, paths: list[str]) -> list[set[str]]:
    """The numbers of each line that ``cite`` (``PATH#KEY``) names: PATH one of ``paths`` (or the end of exactly one
    of them); in a Markdown file the table lines whose first cell is KEY (none: its other lines holding KEY), elsewhere
    the lines holding KEY (with the YAML list items right under it), or every line of a file of at most three where KEY is empty."""
    path, _, key = cite.strip().partition("#")
    named = [p for p in paths if p == path or p.endswith("/" + path)]
    assert len(named) == 1, f"cite {cite!r}: names {len(named)} of the note's files {paths}"
    text = (ROOT / named[0]).read_text().splitlines()
    out = []
    if named[0].endswith(".md"):
        assert key, f"cite {cite!r}: a Markdown file is cited by the first cell of its lines"
        out = [set(_numbers(ln)) for ln in text if ln.startswith("|") and _plain(_cells(ln)[0]) == key] or \
            [set(_numbers(ln)) for ln in text if not ln.startswith("|") and key in ln]  # else its prose
    elif not key:
        assert len(text) <= 3, f"cite {cite!r}: a file of {len(text)} lines is cited by a key"
        out = [set(_numbers(ln)) for ln in text]
    else:
        for i, ln in enumerate(text):
            if key in ln:
                block = [ln] + list(itertools.takewhile(lambda x: x.lstrip().startswith("- "), text[i + 1:]))
                out.append(set(_numbers(" ".join(block))))
    assert out, f"cite {cite!r}: no line of {named[0]} has that key"
    return out


def _row_numbers(row: list[str]) -> list[list[str]]:
    """The numbers of each cell of a row, as a hand-written table shows them (20k: 20000; 51,200: 51200)."""
    return [_numbers(cell) for cell in row]


def _check_annotated(table: Table) -> None:
    note = _annotation(table)
    if "rows of" in note:
        source = ROOT / note["rows of"]
        rows = {tuple(r) for t in md_tables(source) for r in t.rows}
        for i, row in enumerate(table.rows):
            assert tuple(row) in rows, f"{table.where(i)}: not a row of {note['rows of']}: {row}"
            table.checked += 1
        return
    if "numbers from" in note:
        paths = note["numbers from"].split()
        missing = []
        if "cites" in note:
            cites = note["cites"].splitlines()
            assert len(cites) == len(table.rows), f"{table.where()}: one cites line per row"
            # A column that quotes another text (the paper's statements) holds its numbers, not ours.
            quoted = {table.header.index(q.strip()) for q in note.get("quotes", "").split(";") if q.strip()}
            for i, (row, cited) in enumerate(zip(table.rows, cites)):
                lines = [nums for c in cited.split(" & ") for nums in _cited_lines(c, paths)]
                for n in (n for j, cell in enumerate(_row_numbers(row)) if j not in quoted for n in cell):
                    if not any(_shown_in(n, nums) for nums in lines):
                        missing.append(f"{table.where(i)}: {n}")
                    table.checked += 1
            assert missing == [], f"on none of the lines its row cites: {missing}"
            return
        assert "keys" not in note or len(note["keys"].split(";")) == len(table.rows), \
            f"{table.where()}: one key per row"
        keys = [k.strip() for k in note["keys"].split(";")] if "keys" in note else [_plain(r[0]) for r in table.rows]
        lines = _keyed_lines(paths)
        for i, row in enumerate(table.rows):
            for header, numbers in zip(table.header, _row_numbers(row)):
                # The lines of the row's key, or of its column's (a table with an iteration per column).
                own = [nums for key in {keys[i], _plain(header), _plain(header).split(" ")[0]}
                       for nums in lines.get(key, [])]
                for n in numbers:
                    if not any(_shown_in(n, nums) for nums in own):
                        missing.append(f"{table.where(i)}: {n}")
                    table.checked += 1
        assert missing == [], f"in none of {note['numbers from']} on its row's line: {missing}"
        return
    records = tuple(note["records"].split())
    specs = [s.strip() for s in note["rows"].split(";")]
    assert len(specs) == len(table.rows), f"{table.where()}: {len(specs)} row specs for {len(table.rows)} rows"
    seeds = _seeds("seeds " + note["seeds"]) if "seeds" in note else range(50)
    if "columns" in note:
        columns = [c.strip() for c in note["columns"].split(";")]
        assert len(columns) == len(table.header), f"{table.where()}: {len(columns)} column specs"
    else:
        cells = note["cells"].split("/")
        columns = [f"{{row}} {'/'.join(cells)}" if _level_of(h) else "-" for h in table.header]
    level_col = table.header.index("level") if "level" in table.header else None
    for i, (spec, row) in enumerate(zip(specs, table.rows)):
        for col, header, cell in zip(columns, table.header, row):
            if col == "-" or spec == "-":
                if spec == "-" and col != "-":
                    assert not re.search(r"\d", cell), f"{table.where(i)}: a number in a row not from records"
                continue
            if not cell:
                continue
            template, metrics = col.rsplit(" ", 1)
            levels = ([_level_of(header)] if _level_of(header) else [note["level"]] if "level" in note
                      else row[level_col].split(" / "))
            parts = [cell] if len(levels) == 1 else cell.split(" / ")
            assert len(parts) == len(levels), f"{table.where(i)}: {cell!r} for levels {levels}"
            for level, part in zip(levels, parts):
                name = template.replace("{row}", spec)
                _check_cell(table, i, part, _episodes(records, name, level, seeds), metrics.split("/"), f"{name} level {level}")


DOC_TABLES = [t for page in (ROOT / "README.md", ROOT / "docs" / "results.md") for t in md_tables(page)
              if any(re.search(r"\d\.\d", re.sub(r"`[^`]*`", "", c)) for r in t.rows for c in r)]  # numbers outside code


@pytest.mark.parametrize("index", range(len(DOC_TABLES)), ids=[t.where() for t in DOC_TABLES])
def test_doc_tables_are_their_records(index):
    table = DOC_TABLES[index]
    _check_annotated(table)
    assert table.checked > 0, table.where()


def _edited(table: Table, row: int, col: int, old: str, new: str) -> Table:
    rows = [list(r) for r in table.rows]
    assert old in rows[row][col]
    rows[row][col] = rows[row][col].replace(old, new, 1)
    return Table(table.path, table.line, table.header, rows, table.before, table.heading)


def test_a_changed_number_fails_every_kind_of_check():
    path = RESULTS / "baselines.md"
    (table, *_) = md_tables(path)
    assert table.rows[0][:4] == ["0", "dla", "50", "0.80 [0.73, 0.87]"]
    with pytest.raises(AssertionError, match="dla level 0 success_rate shows 0.81, records give 0.80"):
        check_results_table(_edited(table, 0, 3, "0.80 [", "0.81 ["), path.read_text())
    with pytest.raises(AssertionError, match=r"CI \[0.72, 0.87\], records give \[0.73"):
        check_results_table(_edited(table, 0, 3, "[0.73", "[0.72"), path.read_text())
    with pytest.raises(AssertionError, match="49 episodes shown, 50 in the records"):
        check_results_table(_edited(table, 0, 2, "50", "49"), path.read_text())
    headline = next(t for t in DOC_TABLES if t.path.name == "README.md" and t.header[0] == "family")
    assert headline.rows[0][2] == "0.49"
    with pytest.raises(AssertionError, match="greedy level 0 success_rate shows 0.48, records give 0.4857"):
        _check_annotated(_edited(headline, 0, 2, "0.49", "0.48"))
    copied = next(t for t in DOC_TABLES if "rows of: results/baselines.md" in t.before[-200:])
    with pytest.raises(AssertionError, match="not a row of results/baselines.md"):
        _check_annotated(_edited(copied, 0, 3, "0.80 [", "0.81 ["))
    probe = next(t for t in DOC_TABLES if "numbers from: results/joint_probe.md" in t.before[-400:])
    with pytest.raises(AssertionError, match="in none of results/joint_probe.md"):
        _check_annotated(_edited(probe, 0, 3, "0.130", "0.131"))
    # A number of the file on another row's line (arm (a) full replan's deadlocks), or with its sign flipped, fails.
    assert probe.rows[1][3] == "0.193"
    with pytest.raises(AssertionError, match=r"on its row's line: \['docs/results.md:\d+: 0.193'\]"):
        _check_annotated(_edited(probe, 0, 3, "0.130", "0.193"))
    with pytest.raises(AssertionError, match=r"on its row's line: \['docs/results.md:\d+: -0.130'\]"):
        _check_annotated(_edited(probe, 0, 3, "0.130", "-0.130"))
    # A cited row: a number of another row's cited lines (the hierarchical run's wall time on the routing agent's
    # row), or a computed difference with its sign dropped, fails.
    agents = next(t for t in DOC_TABLES if t.header[0] == "agent")
    assert agents.rows[0][5] == "627 s" and agents.rows[1][5] == "580 + 562 s"
    with pytest.raises(AssertionError, match=r"on none of the lines its row cites: \['docs/results.md:\d+: 580'\]"):
        _check_annotated(_edited(agents, 0, 5, "627", "580"))
    sections = next(t for t in DOC_TABLES if t.header[0] == "section")
    assert sections.rows[0][4] == "-0.01"
    with pytest.raises(AssertionError, match=r"on none of the lines its row cites: \['docs/results.md:\d+: 0.01'\]"):
        _check_annotated(_edited(sections, 0, 4, "-0.01", "0.01"))
    # A flipped sign fails a mean and an interval, in a results file and in a table of the docs.
    with pytest.raises(AssertionError, match="dla level 0 success_rate shows -0.80, records give 0.80"):
        check_results_table(_edited(table, 0, 3, "0.80 [", "-0.80 ["), path.read_text())
    with pytest.raises(AssertionError, match=r"CI \[-0.73, 0.87\], records give \[0.73"):
        check_results_table(_edited(table, 0, 3, "[0.73", "[-0.73"), path.read_text())
    with pytest.raises(AssertionError, match="greedy level 0 success_rate shows -0.49, records give 0.4857"):
        _check_annotated(_edited(headline, 0, 2, "0.49", "-0.49"))
    # A paired difference with its sign flipped, or its standard error changed, fails.
    compared = RESULTS / "told_compare.md"
    paired = next(t for t in md_tables(compared) if t.header[0] == "difference")
    assert paired.rows[0][4] == "-0.012 ± 0.010 (50)"
    with pytest.raises(AssertionError, match=r"level 3 shows \+0.012, records give -0.0124"):
        check_results_table(_edited(paired, 0, 4, "-0.012", "+0.012"), compared.read_text())
    with pytest.raises(AssertionError, match="level 3 standard error 0.011"):
        check_results_table(_edited(paired, 0, 4, "0.010", "0.011"), compared.read_text())
    with pytest.raises(AssertionError, match="no comment above it"):
        _check_annotated(Table(headline.path, headline.line, headline.header, headline.rows, "text without a note"))


def test_the_interval_is_the_packages_bootstrap_and_a_plain_percentile_bootstrap():
    # The bootstrap written here and sb3_flatland.reporting.bootstrap_ci give the same interval on the same seeded
    # resamples, negative values and NaNs (left out) included; and the interval is what the resampling gives by hand.
    gen = np.random.default_rng(7)
    cases = [gen.normal(size=50).tolist(), (-gen.random(30)).tolist(), [0.0, 1.0] * 25, [0.5, math.nan, -2.0, 3.0],
             [1.25], [math.nan], (gen.integers(0, 5, size=13) - 2.0).tolist()]
    for values in cases:
        mine, theirs = percentile_bootstrap(values), bootstrap_ci(values)
        assert np.allclose(mine, theirs, rtol=0, atol=1e-12, equal_nan=True), (values, mine, theirs)
    x = np.array([0.0, 0.0, 1.0, 1.0])
    draws = np.random.default_rng(0).integers(0, 4, size=(2000, 4))
    means = np.sort(x[draws].mean(axis=1))
    # numpy's default (linear) percentile of 2000 sorted means: 2.5% lies 0.025 * 1999 = 49.975 into them.
    lo = means[49] + 0.975 * (means[50] - means[49])
    hi = means[1949] + 0.025 * (means[1950] - means[1949])
    assert percentile_bootstrap(x.tolist()) == (0.5, pytest.approx(lo, abs=1e-15), pytest.approx(hi, abs=1e-15))
    # A mean whose sign is flipped is a different mean: -0.5 is not shown for 0.5, a zero is shown for -0.001.
    assert not _same("-0.50", 0.5) and _same("0.50", 0.5) and _same("0.00", -0.001) and not _same("0.50", -0.5)
