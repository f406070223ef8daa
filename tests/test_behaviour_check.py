"""The refactor of issue 26 (one definition per concept) changed no behaviour: the records of ``maze``, ``pp_decisions``
and ``conflict_aware`` (and greedy and maze under the paper's decision set) on 5 levels x 10 test seeds, made by
``scripts/evaluate.py`` at revision e650975 (before) and after the refactor, agree on every metric of every episode.

``results/behaviour_check/README.md`` has the commands. The folder is outside ``results/*.csv``, so the sampled
reproduction (``tests/test_results.py``) does not re-run these rows; it ties the current code to the older records
there.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from sb3_flatland.evaluation import read_records
from sb3_flatland.sim.metrics import EpisodeMetrics

pytestmark = pytest.mark.doc

FOLDER = Path(__file__).resolve().parents[1] / "results" / "behaviour_check"
RUNS = {"default": 150, "shield": 150, "decision_points": 100}
BEFORE = "e650975"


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


@pytest.mark.parametrize("run", RUNS)
def test_every_episode_has_the_same_metrics_before_and_after(run):
    before, after = FOLDER / f"before_{run}.csv", FOLDER / f"after_{run}.csv"
    assert len(read_records(before)) == RUNS[run]
    assert {r["git_rev"] for r in read_records(before)} == {BEFORE}
    assert BEFORE not in {r["git_rev"] for r in read_records(after)}
    assert differences(before, after) == []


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
