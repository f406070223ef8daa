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
from functools import lru_cache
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
#: Survivors that cannot change behaviour, by (mutated function, the changed line as the mutant has it): why.
#: Each was read against the code it mutates. Keyed by the change, not by mutmut's number (a change to a function
#: renumbers its mutants); an explanation that no surviving mutant makes is reported (the code changed).
EQUIVALENT: dict[tuple[str, str], str] = {
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'if self.binding and sourced and len(ok) >= 1:'):
        'the binding applied to a decision with one option too: that option is the intended route (nothing changes) '
        'or the intended route is none of the options (nothing is bound)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'last = self._blocker.get(None)'):
        'the fast path of `_meets` (the blocker found last time, if its commitment still stands) is off: the full check finds that blocker as well (it is committed, indexed by its route, and walked exactly)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'last = self._blocker.get(id(None))'):
        'the fast path of `_meets` (the blocker found last time, if its commitment still stands) is off: the full check finds that blocker as well (it is committed, indexed by its route, and walked exactly)',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'n_granted -= 1'):
        'the grant count steps by -1 or 2 instead of 1: it is only compared for equality, and it still changes at every grant',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'n_granted += 2'):
        'the grant count steps by -1 or 2 instead of 1: it is only compared for equality, and it still changes at every grant',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'primary = None  # the route it is indexed by'):
        'the primary route not recognised: its edges also go to `extra`, the second routes of this call, which only adds candidates (it only proposes candidates, which are then checked against their commitments exactly, so an extra candidate changes no answer)',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'primary = commits[h][0][0] if (h in commits) and False else None  # the route it is indexed by'):
        'the primary route not recognised: its edges also go to `extra`, the second routes of this call, which only adds candidates (it only proposes candidates, which are then checked against their commitments exactly, so an extra candidate changes no answer)',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'primary = commits[h][0][1] if h in commits else None  # the route it is indexed by'):
        'the primary route not recognised: its edges also go to `extra`, the second routes of this call, which only adds candidates (it only proposes candidates, which are then checked against their commitments exactly, so an extra candidate changes no answer)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_follow',
     'for h in [h for h in followed if h in commits]:'):
        'the index of routes by edge keeps edges a train has passed (a superset): it only proposes candidates, which are then checked against their commitments exactly, so an extra candidate changes no answer (trains that left the map stay indexed; those on it are indexed again)',
    ('sb3_flatland.sim.shield.xǁShieldǁintended',
     'if len(self._intended) >= 1 << 12:  # paths replaced by replanning leave entries behind'):
        'the bound at which the intended routes are forgotten (with the memos keyed by their ids, cleared together): every entry is checked against the path it was made for, and the memos never outlive the objects they name',
    ('sb3_flatland.sim.shield.xǁShieldǁintended',
     'if len(self._intended) > 1 >> 12:  # paths replaced by replanning leave entries behind'):
        'the bound at which the intended routes are forgotten (with the memos keyed by their ids, cleared together): every entry is checked against the path it was made for, and the memos never outlive the objects they name',
    ('sb3_flatland.sim.shield.xǁShieldǁintended',
     'if len(self._intended) > 2 << 12:  # paths replaced by replanning leave entries behind'):
        'the bound at which the intended routes are forgotten (with the memos keyed by their ids, cleared together): every entry is checked against the path it was made for, and the memos never outlive the objects they name',
    ('sb3_flatland.sim.shield.xǁShieldǁintended',
     'if len(self._intended) > 1 << 13:  # paths replaced by replanning leave entries behind'):
        'the bound at which the intended routes are forgotten (with the memos keyed by their ids, cleared together): every entry is checked against the path it was made for, and the memos never outlive the objects they name',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'if dispatch or j == 0:'):
        'which granted route is entered into the index of routes by edge during the call: a route not entered goes to `extra` instead (a dispatch has no primary route), which proposes the same candidate for the trains served after it; an extra entry only adds candidates; from the next timestep `_follow` indexes the train by the route it is on',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'if dispatch and j != 0:'):
        'which granted route is entered into the index of routes by edge during the call: a route not entered goes to `extra` instead (a dispatch has no primary route), which proposes the same candidate for the trains served after it; an extra entry only adds candidates; from the next timestep `_follow` indexes the train by the route it is on',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'if dispatch and j == 1:'):
        'which granted route is entered into the index of routes by edge during the call: a route not entered goes to `extra` instead (a dispatch has no primary route), which proposes the same candidate for the trains served after it; an extra entry only adds candidates; from the next timestep `_follow` indexes the train by the route it is on',
    ('sb3_flatland.sim.simulator.xǁSimulatorǁ_translate',
     'if len(handles) == len(self._pending) and set(map(type, handles + values)) < {int}:'):
        'the fast path of `_translate` (plain ints, every pending train answered) taken for fewer answers: the others go the long way, which gives the same Flatland actions for a valid answer and raises for an invalid one, which the fast path hands to it too',
    ('sb3_flatland.sim.simulator.xǁSimulatorǁ_translate',
     'if min(handles) >= 1 and max(handles) < self.n_trains and min(values) >= 0 and max(values) <= 2:'):
        'the fast path of `_translate` (plain ints, every pending train answered) taken for fewer answers: the others go the long way, which gives the same Flatland actions for a valid answer and raises for an invalid one, which the fast path hands to it too',
    ('sb3_flatland.sim.simulator.xǁSimulatorǁ_translate',
     'if min(handles) >= 0 and max(handles) < self.n_trains and min(values) > 0 and max(values) <= 2:'):
        'the fast path of `_translate` (plain ints, every pending train answered) taken for fewer answers: the others go the long way, which gives the same Flatland actions for a valid answer and raises for an invalid one, which the fast path hands to it too',
    ('sb3_flatland.sim.simulator.xǁSimulatorǁ_translate',
     'if min(handles) >= 0 and max(handles) < self.n_trains and min(values) >= 1 and max(values) <= 2:'):
        'the fast path of `_translate` (plain ints, every pending train answered) taken for fewer answers: the others go the long way, which gives the same Flatland actions for a valid answer and raises for an invalid one, which the fast path hands to it too',
    ('sb3_flatland.sim.simulator.xǁSimulatorǁ_translate',
     'if min(handles) >= 0 and max(handles) < self.n_trains and min(values) >= 0 and max(values) < 2:'):
        'the fast path of `_translate` (plain ints, every pending train answered) taken for fewer answers: the others go the long way, which gives the same Flatland actions for a valid answer and raises for an invalid one, which the fast path hands to it too',
    ('sb3_flatland.sim.shield.xǁShieldǁroute',
     'r = None'):
        "the route cache skipped: `_on_track` and the track's own cache of its suffixes give the same Route object",
    ('sb3_flatland.sim.shield.xǁShieldǁroute',
     'r = self._routes.get(None)'):
        "the route cache skipped: `_on_track` and the track's own cache of its suffixes give the same Route object",
    ('sb3_flatland.sim.shield.xǁShieldǁdeviation',
     'key = sim._offset_list[handle] - state'):
        'the cache key offset - state instead of offset + state: offsets are multiples of the number of states, so (target, state) -> key stays one-to-one',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'r = (sourced and self.intended(h, s)) or cache.get(None) or self.route(h, s)'):
        'the route cache looked up under None: `self.route` returns the same cached Route',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'n_granted = 1'):
        'grants counted from 1 instead of 0: the count is only compared with itself (the memo)',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'order = sorted(range(len(asked)), key=lambda i: (asked[i][0] in declined, asked[i][1], asked[i][1]))'):
        'the tie-break by handle replaced: `asked` comes in handle order (its contract) and `sorted` is stable, so ties keep handle order',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'out: list[tuple[bool, bool]] = [(False, True)] * len(asked)'):
        'the initial answers: every entry is assigned in the loop (`order` covers all of them)',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'out: list[tuple[bool, bool]] = [(True, False)] * len(asked)'):
        'the initial answers: every entry is assigned in the loop (`order` covers all of them)',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'seen = None'):
        'the memo of dispatch answers never hits: every answer is computed afresh, and a hit is only ever taken where no grant came since, when the fresh answer is the same',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'seen = memo.get(None)'):
        'the memo of dispatch answers never hits: every answer is computed afresh, and a hit is only ever taken where no grant came since, when the fresh answer is the same',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'seen = memo.get(id(None))'):
        'the memo of dispatch answers never hits: every answer is computed afresh, and a hit is only ever taken where no grant came since, when the fresh answer is the same',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'ok.append(None)'):
        'a memo hit answers None instead of its answer: a hit only ever carries a refusal (an allowed dispatch is a grant, which moves the count past the entry), and None reads as false like it',
    ('sb3_flatland.sim.shield.xǁShieldǁ_leave',
     'owners[e].discard(None)'):
        'the index of routes by edge keeps edges a train has passed (a superset): it only proposes candidates, which are then checked against their commitments exactly, so an extra candidate changes no answer',
    ('sb3_flatland.sim.shield.xǁShieldǁ_follow',
     'if track is r.track and start < r.start:'):
        'a train that has not moved along its track is indexed again (left, then entered on the same route): the same index',
    ('sb3_flatland.sim.shield.xǁShieldǁ_follow',
     'if start <= r.start:'):
        'a train that has not moved along its track drops no edge either way: the same index',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'last = None'):
        'the fast path of `_meets` (the blocker found last time, if its commitment still stands) is off: the full check finds that blocker as well (it is committed, indexed by its route, and walked exactly)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'if any(c[1] is theirs and c[1] == k for c in commits.get(b, ())):'):
        'the fast path of `_meets` (the blocker found last time, if its commitment still stands) is off: the full check finds that blocker as well (it is committed, indexed by its route, and walked exactly)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'if any(c[0] is theirs and c[1] == k for c in commits.get(None, ())):'):
        'the fast path of `_meets` (the blocker found last time, if its commitment still stands) is off: the full check finds that blocker as well (it is committed, indexed by its route, and walked exactly)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'self._blocker[id(r)] = None'):
        'the fast path of `_meets` (the blocker found last time, if its commitment still stands) is off: the full check finds that blocker as well (it is committed, indexed by its route, and walked exactly)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'self._blocker[id(None)] = (b, theirs, k)'):
        'the fast path of `_meets` (the blocker found last time, if its commitment still stands) is off: the full check finds that blocker as well (it is committed, indexed by its route, and walked exactly)',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'if len(memo) >= 1 << 18:'):
        'the memo of `head_on` walks is off or cleared more or less often: each walk is recomputed, the same answer',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'if len(memo) > 1 >> 18:'):
        'the memo of `head_on` walks is off or cleared more or less often: each walk is recomputed, the same answer',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'if len(memo) > 2 << 18:'):
        'the memo of `head_on` walks is off or cleared more or less often: each walk is recomputed, the same answer',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'if len(memo) > 1 << 19:'):
        'the memo of `head_on` walks is off or cleared more or less often: each walk is recomputed, the same answer',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'hit = None'):
        'the memo of `head_on` walks is off or cleared more or less often: each walk is recomputed, the same answer',
    ('sb3_flatland.sim.shield.xǁShieldǁ_meets',
     'hit = memo.get(None)'):
        'the memo of `head_on` walks is off or cleared more or less often: each walk is recomputed, the same answer',
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'if (len(self.index) < len(self.edges)) or True else frozenset()'):
        'every edge of every track counted as repeated: passed edges stay indexed, it only proposes candidates, which are then checked against their commitments exactly, so an extra candidate changes no answer',
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'if len(self.index) <= len(self.edges) else frozenset()'):
        'the repeated edges computed for every track, not only those with a repeat: the same (empty) set',
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'self.hold_after = [1] * (n + 1)'):
        'the initial `hold_after`: every entry is assigned (the loop, then the last)',
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'self.hold_after = [0] * (n + 2)'):
        "one more `hold_after` entry, never read (a route starts at most at the track's end)",
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'nxt = n + 1'):
        'after the last hold the stretch runs to position n + 1 instead of n - 1: a slice past the end of the edges is the same slice',
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'for i in range(n - 1, -2, -1):'):
        'the loop runs once more, for i = -1, writing the last entry, which is assigned after the loop',
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'self.hold_after[n] = n + 1'):
        "the stretch from the track's end: edges[n:n + 2] and edges[n:n] are both empty",
    ('sb3_flatland.sim.shield.xǁTrackǁ__init__',
     'self.hold_after[n] = n - 2'):
        "the stretch from the track's end: edges[n:n - 1] and edges[n:n] are both empty",
    ('sb3_flatland.sim.shield.xǁRouteǁ__init__',
     'def __init__(self, track: Track, start: int = 1) -> None:'):
        'the default of `start`: every caller passes it',
    ('sb3_flatland.sim.deadlocks.x__on_long_cycles',
     'if not reciprocated or len(edges)'):
        'len(edges) / 2 instead of // 2: the test comes after `reciprocated`, and a reciprocated set of edges has an even count',
    ('sb3_flatland.sim.metrics.x_compute_metrics',
     'arrived = arrival_time > 0'):
        "arrived as arrival_time > 0 instead of >= 0: Flatland's arrival time is -1 or at least 1 (a train enters the map at step 1 at the earliest)",
    ('sb3_flatland.sim.metrics.x_compute_metrics',
     'arrived = arrival_time >= 1'):
        "arrived as arrival_time >= 1 instead of >= 0: Flatland's arrival time is -1 or at least 1",
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'break'):
        "a memo hit is a dispatch's, and a dispatch has one option (the simulator asks dispatches without Deviate): leaving the loop after it ends the loop as `continue` does",
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'good = memo[id(None)] = (n_granted, not self._meets(h, r, commits, extra, held))'):
        'the dispatch memo stored under the id of None, which no route has: it never hits, every answer is computed afresh',
    ('sb3_flatland.sim.shield.xǁShieldǁallowed',
     'good = memo[id(r)] = (n_granted, not self._meets(None, r, commits, extra, held))'):
        'a dispatching train left out of its own check by None instead of its handle: off the map it is in no commitment, not in the index of routes by edge (`_follow` drops trains off the map) and never a recorded blocker, so there is nothing of it to leave out',
    ('sb3_flatland.sim.decision_sets.x_decision_states',
     'out.flags.writeable = None'):
        "numpy sets the flag from the value's truth: None makes the array read-only, as False does",
    ('sb3_flatland.sim.simulator.xǁSimulatorǁ_translate',
     'if min(handles) > 0 and max(handles) < self.n_trains and min(values) >= 0 and max(values) <= 2:'):
        'the fast path of `_translate` (plain ints, every pending train answered) taken for fewer answers: the others go the long way, which gives the same Flatland actions for a valid answer and raises for an invalid one, which the fast path hands to it too',
    ('sb3_flatland.sim.simulator.xǁSimulatorǁ_translate',
     'if type(None) is int:'):
        'the shortcut for a plain int skipped: `int(a)` of an int is the same int, which then passes the same checks',
}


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


@lru_cache(maxsize=None)
def _diff(work: Path, name: str) -> str:
    res = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=work, capture_output=True, text=True)
    lines = [ln for ln in res.stdout.splitlines()[1:] if ln[:1] in "-+" and ln and not ln.startswith(("---", "+++"))]
    return " / ".join(ln.strip() for ln in lines)


def _change(work: Path, name: str) -> tuple[str, str]:
    """EQUIVALENT's key of mutant ``name``: its function and its changed line (the first line it adds)."""
    added = [ln[1:].strip() for ln in _diff(work, name).split(" / ") if ln.startswith("+")]
    return name.rpartition("__mutmut_")[0], added[0] if added else ""


def report(base: Path, out: Path, command: str) -> bool:
    """Write the table of every group's run under ``base``; whether each module reaches the bar (85 % killed, every
    mutant tried, every survivor explained)."""
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    modules = [m for g in GROUPS for m in g.modules]
    changed = subprocess.run(["git", "log", "-1", "--format=%h", "--", *modules], cwd=ROOT, capture_output=True,
                             text=True).stdout.strip()
    rows, survivors, timed_out, runs, ok = [], [], [], [], True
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
            explained = sum(_change(work, k) in EQUIVALENT for k in left)
            # A mutant that makes the tests run for ever is caught too (mutmut's own score counts it so).
            score = (killed + c["timeout"]) / tried if tried else 0.0
            ok &= bool(codes) and tried == len(codes) and killed / tried >= 0.85 and explained == len(left)
            label = f"`{m}`" + (" (mask code)" if g.functions and m.endswith("simulator.py") else "")
            rows.append(f"| {label} | {len(codes)} | {tried} | {killed} | {c['survived']} | {c['timeout']} "
                        f"| {c['no tests']} | {killed / tried if tried else 0.0:.1%} | {score:.1%} "
                        f"| {(killed + c['timeout']) / (tried - explained) if tried > explained else 0.0:.1%} "
                        f"| {explained} of {len(left)} |")
            survivors += [(work, k, _status(codes[k])) for k in sorted(left, key=_order)]
            timed_out += [(work, k) for k in sorted((k for k, v in codes.items() if _status(v) == "timeout"), key=_order)]
    text = [
        "# Mutation testing: the shield, the deadlock finder, the metrics, the decision sets and the masks",
        "",
        f"Revision `{rev}` (the mutated modules last changed at `{changed}`; a resumed run keeps the results of "
        "unchanged functions and tries the survivors again).",
        f"mutmut {_version()}, run by `make mutation` (`{command}`): each mutant against the fast tests",
        "that reach its function (mutmut records which tests call which function; `-m \"not slow\"`, fastest first,",
        "stopping at the first failure), one process at a time, in copies of the package and the tests:",
        "",
        *runs,
        "",
        "Killed: a test failed; timed out: the tests ran past mutmut's limit (a loop the mutant made endless; caught,",
        "like a kill, and counted apart); survived: every test passed; no test reaches it: no selected test calls the",
        "function. Caught: killed or timed out, of the mutants tried; of the non-equivalent: of those tried less the",
        "survivors explained below as equivalent (the usual mutation score).",
        "",
        "| module | mutants | tried | killed | survived | timed out | no test reaches it | killed (%) | caught (%) | caught of the non-equivalent (%) | survivors explained |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "## Survivors",
        "",
    ]
    # An explanation of a mutant that timed out this time (a slower equivalent one, on a loaded machine) still has
    # its mutant.
    made = {_change(work, k) for work, k, _ in survivors} | {_change(work, k) for work, k in timed_out}
    stale = sorted(k for k in EQUIVALENT if k not in made)
    ok &= not stale
    if stale:
        text += ["Explanations in `scripts/mutation.py` of changes no surviving mutant makes (the code or the tests "
                 "changed): " + ", ".join(f"`{f.replace('sb3_flatland.sim.', '')}`: `{c}`" for f, c in stale), ""]
    if survivors:
        text += ["| mutant | status | the change | why it cannot change behaviour |", "|---|---|---|---|"]
        for work, k, s in survivors:
            change = _diff(work, k).replace("|", "\\|").replace("`", "'")
            why = EQUIVALENT.get(_change(work, k), "**not explained**").replace("|", "\\|")
            text.append(f"| `{k.replace('sb3_flatland.sim.', '')}` | {s} | `{change}` | {why} |")
    else:
        text.append("None.")
    if timed_out:
        text += ["", "## Timed out (caught)", "", "| mutant | the change |", "|---|---|"]
        text += [f"| `{k.replace('sb3_flatland.sim.', '')}` | `{_diff(work, k).replace('|', chr(92) + '|').replace('`', chr(39))}` |"
                 for work, k in timed_out]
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
    p.add_argument("--retry-timeouts", action="store_true",
                   help="on resume, try the timed-out mutants again too (a loaded machine can time out a slow test)")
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
                             if _status(v) == "survived" or (a.retry_timeouts and _status(v) == "timeout")] \
                    if not a.fresh else []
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
