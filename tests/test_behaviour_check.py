"""The refactor of issue 26 (one definition per concept) changed no behaviour: the records of ``maze_paper`` (named
``maze`` then), ``pp_decisions`` and ``conflict_aware`` (and greedy and it under the paper's decision set) on 5 levels
x 10 test seeds, made by ``scripts/evaluate.py`` at revision e650975 (before) and after the refactor, agree on every metric of every episode;
and the code as it is now plays them again: a sample of the episodes (every controller's cheapest, plus ``SAMPLE``
drawn per controller by a generator seeded with its run and name) is re-played and compared on every metric field.

``results/behaviour_check/README.md`` has the commands. ``tests/test_results.py`` leaves this folder to this module.
"""

from __future__ import annotations

import csv
import random
from pathlib import Path

import pytest

from sb3_flatland.evaluation import _evaluate_task, read_records, split_controller_name
from sb3_flatland.parallel import init_worker, run_tasks
from sb3_flatland.sim.metrics import EpisodeMetrics

FOLDER = Path(__file__).resolve().parents[1] / "results" / "behaviour_check"
RUNS = {"default": 150, "shield": 150, "decision_points": 100}
BEFORE = "e650975"
#: Episodes re-played per controller besides its cheapest.
SAMPLE = 2


def _same(a, b) -> bool:
    """Equal, or both NaN (the arrival delay of an episode in which no train arrived)."""
    return a == b or (a != a and b != b)


def _by_key(path: Path) -> dict[tuple, dict]:
    return {(r["controller"], r["level"], r["seed"]): r for r in read_records(path)}


def differences(before_path: Path, after_path: Path) -> list[tuple]:
    """``(episode, metric, before, after)`` of every metric that differs; the episodes must be the same."""
    before, after = _by_key(before_path), _by_key(after_path)
    assert sorted(before) == sorted(after)
    return [(k, f, before[k][f], after[k][f]) for k in before for f in EpisodeMetrics.field_names()
            if not _same(before[k][f], after[k][f])]


def sampled_rows(run: str) -> list[dict]:
    """Every controller's cheapest row of ``after_RUN.csv`` (fewest trains, then the lowest level, then the shortest
    wall time) and ``SAMPLE`` others, drawn by a generator seeded with the run and the controller."""
    by_controller: dict[str, list[dict]] = {}
    for r in read_records(FOLDER / f"after_{run}.csv"):
        by_controller.setdefault(r["controller"], []).append(r)
    out = []
    for controller, rows in by_controller.items():
        cheapest = min(rows, key=lambda r: (r["n_trains"], r["level"], r["wall_time_s"], r["seed"]))
        others = [r for r in rows if r is not cheapest]
        out += [cheapest] + random.Random(f"{run}:{controller}").sample(others, SAMPLE)
    return out


@pytest.fixture(scope="module")
def replayed() -> dict[tuple, dict]:
    """The sampled episodes of every run re-played on two worker processes: ``{(controller, level, seed): metrics}``
    (the runs' controller names differ, so one key names one episode)."""
    tasks = []
    for run in RUNS:
        for r in sampled_rows(run):
            spec, options = split_controller_name(r["controller"])
            tasks.append((spec, r["level"], r["seed"], options))
    return {(rec.controller, rec.level, rec.seed): rec.metrics.as_dict()
            for rec in run_tasks(_evaluate_task, tasks, workers=2, initializer=init_worker)}


@pytest.mark.doc
@pytest.mark.parametrize("run", RUNS)
def test_every_episode_has_the_same_metrics_before_and_after(run):
    before, after = FOLDER / f"before_{run}.csv", FOLDER / f"after_{run}.csv"
    assert len(read_records(before)) == RUNS[run]
    assert {r["git_rev"] for r in read_records(before)} == {BEFORE}
    assert BEFORE not in {r["git_rev"] for r in read_records(after)}
    assert differences(before, after) == []


@pytest.mark.parametrize("run", RUNS)
def test_the_code_now_replays_a_sample_of_the_episodes(run, replayed):
    rows = sampled_rows(run)
    controllers = {r["controller"] for r in read_records(FOLDER / f"after_{run}.csv")}
    assert {r["controller"] for r in rows} == controllers and len(rows) == (1 + SAMPLE) * len(controllers)
    assert len({(r["controller"], r["level"], r["seed"]) for r in rows}) == len(rows)
    before = _by_key(FOLDER / f"before_{run}.csv")
    found = []
    for r in rows:
        key = (r["controller"], r["level"], r["seed"])
        m = replayed[key]
        found += [(key, f, r[f], m[f]) for f in EpisodeMetrics.field_names()
                  if not (_same(r[f], m[f]) and _same(before[key][f], m[f]))]
    assert found == []


@pytest.mark.doc
def test_the_check_finds_an_edited_metric(tmp_path):
    rows = list(csv.DictReader((FOLDER / "after_default.csv").open(newline="")))
    rows[7]["n_arrived"] = str(int(rows[7]["n_arrived"]) + 1)
    edited = tmp_path / "after.csv"
    with edited.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (found,) = differences(FOLDER / "before_default.csv", edited)
    assert found[1] == "n_arrived" and found[3] == found[2] + 1
