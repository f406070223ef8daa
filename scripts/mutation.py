"""Mutation testing of the shield, the deadlock finder, the metrics, the decision sets and the simulator's mask code
(make mutation; results/mutation.md).

mutmut (the dev extra) runs in scratch copies of the package and the tests (build/mutation/GROUP/, never the working
tree), one per group of GROUPS: each mutant of the group's modules is run against the group's fast tests that reach
it (mutmut records which tests call which function), fastest first, one process at a time. A rerun resumes: mutants
with a result keep it, but survivors and time-outs are tried again against the current tests (``--fresh`` starts
over; a group limited to some functions reruns them all). The report counts
killed / survived / timed out per module and lists every survivor with its change and, from EQUIVALENT below, why it
cannot change behaviour.

    python scripts/mutation.py                 # run (or resume) every group, then write results/mutation.md
    python scripts/mutation.py --groups core   # only the shield, the deadlock finder and the metrics
    python scripts/mutation.py --report-only   # rewrite the report from build/mutation/
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Group:
    """One mutmut run: the modules it mutates (only the functions matching ``functions``, if given: mutmut then
    reruns them all each time), the fast tests that reach them (tests marked slow are left out: -m "not slow")."""

    name: str
    modules: tuple[str, ...]
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ()


GROUPS = (
    Group("core", ("sb3_flatland/sim/shield.py", "sb3_flatland/sim/deadlocks.py", "sb3_flatland/sim/metrics.py"),
          ("tests/test_mutants.py", "tests/test_shield.py", "tests/test_shield_cases.py", "tests/test_sim.py",
           "tests/test_properties.py")),
    # The decision sets, and the simulator's mask code: the codes of the pending decisions with and without the
    # shield (_base_codes, _shielded_codes, refresh_masks) and the check of answers against the masks (_translate).
    Group("masks", ("sb3_flatland/sim/decision_sets.py", "sb3_flatland/sim/simulator.py"),
          ("tests/test_mutants.py", "tests/test_decision_sets.py", "tests/test_view_masks.py", "tests/test_sim.py",
           "tests/test_shield.py", "tests/test_shield_cases.py"),
          ("sb3_flatland.sim.decision_sets.*", "sb3_flatland.sim.simulator.x__base_codes__mutmut_*",
           "sb3_flatland.sim.simulator.xǁSimulatorǁ_shielded_codes__mutmut_*",
           "sb3_flatland.sim.simulator.xǁSimulatorǁrefresh_masks__mutmut_*",
           "sb3_flatland.sim.simulator.xǁSimulatorǁ_translate__mutmut_*")),
)
#: A pytest plugin for the copy: each mutant's tests run fastest first (mutmut stops at the first failure), by the
#: durations mutmut recorded.
ORDER_PLUGIN = '''import json, pathlib, pytest
@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items):
    stats = pathlib.Path(__file__).parent / "mutmut-stats.json"
    if stats.exists():
        duration = json.loads(stats.read_text()).get("duration_by_test", {})
        items.sort(key=lambda item: duration.get(item.nodeid, 0.0))
'''
#: Survivors that cannot change behaviour, by mutant name: why.
EQUIVALENT: dict[str, str] = {}


def _status(code: int | None) -> str:
    """mutmut's name for an exit code; a crash of the tests (a segfault) counts as killed."""
    from mutmut.stats import status_by_exit_code
    s = status_by_exit_code[code]
    return "killed" if s == "segfault" else s


def _config(g: Group) -> str:
    return "\n".join([
        "", "[tool.mutmut]", 'source_paths = ["sb3_flatland"]', f"only_mutate = {json.dumps(list(g.modules))}",
        f"pytest_add_cli_args_test_selection = {json.dumps(list(g.tests))}",
        'pytest_add_cli_args = ["-m", "not slow", "-p", "no:cacheprovider", "-p", "mutation_order"]',
        'also_copy = ["mutation_order.py"]', "use_git_change_detection = false",
        # A mutant that loops for ever is stopped after 6x the CPU time of its tests (+1 s), not mutmut's 30x.
        "timeout_multiplier = 3.0", ""])


def prepare(work: Path, g: Group, fresh: bool) -> None:
    if fresh and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    for name in ("sb3_flatland", "tests"):
        shutil.copytree(ROOT / name, work / name, ignore=ignore, dirs_exist_ok=True)
    shutil.copy2(ROOT / "setup.cfg", work / "setup.cfg")
    (work / "mutation_order.py").write_text(ORDER_PLUGIN)
    (work / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text() + _config(g))


def _results(work: Path, g: Group) -> dict[str, dict[str, int | None]]:
    """Exit code by mutant name, per module (mutmut's .meta files; only the functions of ``g.functions``)."""
    out = {}
    for m in g.modules:
        meta = work / "mutants" / (m + ".meta")
        codes = json.loads(meta.read_text())["exit_code_by_key"] if meta.exists() else {}
        out[m] = {k: v for k, v in codes.items() if not g.functions or any(fnmatch(k, f) for f in g.functions)}
    return out


def _diff(work: Path, name: str) -> str:
    res = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=work, capture_output=True, text=True)
    lines = [ln for ln in res.stdout.splitlines()[1:] if re.match(r"[-+] ", ln) and not ln.startswith(("---", "+++"))]
    return " / ".join(ln.strip() for ln in lines)


def report(base: Path, out: Path, command: str) -> bool:
    """Write the table of every group's run under ``base``; whether each module reaches the bar (85 % killed, every
    mutant tried, every survivor explained)."""
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    rows, survivors, runs, ok = [], [], [], True
    for g in GROUPS:
        work = base / g.name
        runs.append(f"- `{g.name}` (`{work.relative_to(ROOT) if work.is_relative_to(ROOT) else work}/`): "
                    + ", ".join(f"`{t}`" for t in g.tests)
                    + (f"; only the functions {', '.join(f'`{f}`' for f in g.functions)}" if g.functions else ""))
        for m, codes in _results(work, g).items():
            c = Counter(_status(v) for v in codes.values())
            tried = sum(n for s, n in c.items() if s not in ("not checked", "skipped", "check was interrupted by user"))
            killed = c["killed"] + c["caught by type check"]
            left = [k for k, v in codes.items() if _status(v) in ("survived", "no tests", "suspicious")]
            explained = sum(k in EQUIVALENT for k in left)
            score = killed / tried if tried else 0.0
            ok &= bool(codes) and tried == len(codes) and score >= 0.85 and explained == len(left)
            label = f"`{m}`" + (" (mask code)" if g.functions and m.endswith("simulator.py") else "")
            rows.append(f"| {label} | {len(codes)} | {tried} | {killed} | {c['survived']} | {c['timeout']} "
                        f"| {c['no tests']} | {score:.1%} | {explained} of {len(left)} |")
            survivors += [(work, k, _status(codes[k])) for k in sorted(left, key=_order)]
    text = [
        "# Mutation testing: the shield, the deadlock finder, the metrics, the decision sets and the masks",
        "",
        f"Revision `{rev}`. mutmut {_version()}, run by `make mutation` (`{command}`): each mutant against the fast tests",
        "that reach its function (mutmut records which tests call which function; `-m \"not slow\"`, fastest first,",
        "stopping at the first failure), one process at a time, in copies of the package and the tests:",
        "",
        *runs,
        "",
        "Killed: a test failed; timed out: the tests ran past mutmut's limit (counted apart, not as killed); survived:",
        "every test passed; no test reaches it: no selected test calls the function.",
        "",
        "| module | mutants | tried | killed | survived | timed out | no test reaches it | killed (%) | survivors explained |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "## Survivors",
        "",
    ]
    if survivors:
        text += ["| mutant | status | the change | why it cannot change behaviour |", "|---|---|---|---|"]
        for work, k, s in survivors:
            change = _diff(work, k).replace("|", "\\|").replace("`", "'")
            why = EQUIVALENT.get(k, "**not explained**").replace("|", "\\|")
            text.append(f"| `{k.replace('sb3_flatland.sim.', '')}` | {s} | `{change}` | {why} |")
    else:
        text.append("None.")
    out.write_text("\n".join(text) + "\n")
    return ok


def _version() -> str:
    from importlib.metadata import version
    return version("mutmut")


def _order(name: str) -> tuple:
    base, _, n = name.rpartition("__mutmut_")
    return base, int(n) if n.isdigit() else 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, default=ROOT / "build" / "mutation", help="the scratch copies (one per group)")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "mutation.md")
    p.add_argument("--groups", nargs="+", choices=[g.name for g in GROUPS], default=[g.name for g in GROUPS],
                   help="the runs to do (the report covers all)")
    p.add_argument("--fresh", action="store_true", help="start over (default: resume)")
    p.add_argument("--report-only", action="store_true", help="write the report from the last runs")
    p.add_argument("--max-children", type=int, default=1)
    a = p.parse_args()
    command = "python scripts/mutation.py" + (" --fresh" if a.fresh else "")
    if not a.report_only:
        for g in GROUPS:
            if g.name in a.groups:
                work = a.work / g.name
                # The survivors of an earlier run are tried again: the tests may have changed since (mutmut keeps
                # a mutant's result while its function is unchanged).
                survivors = [k for codes in _results(work, g).values() for k, v in codes.items()
                             if _status(v) == "survived"] if not a.fresh else []
                prepare(work, g, a.fresh)
                run = [sys.executable, "-m", "mutmut", "run", "--max-children", str(a.max_children)]
                if survivors:
                    subprocess.run(["nice", "-n", "19", *run, *survivors], cwd=work, check=False)
                subprocess.run(["nice", "-n", "19", *run, *g.functions], cwd=work, check=False)
    ok = report(a.work, a.out, command)
    print(a.out.read_text())
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
