"""Evaluation harness: records, resume, summaries, figures, GIFs; smoke runs of greedy and Deadlock Avoidance."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from sb3_flatland.controllers import GreedyDispatcher, GreedyRouter, HierarchicalController
from sb3_flatland.registry import make_controller
from sb3_flatland.errors import InvalidSeedError, UnknownNameError
from sb3_flatland.evaluation import RECORD_FIELDS, drop_records, evaluate, evaluate_episode, make_simulator, read_records, run_episode
from sb3_flatland.reporting import bootstrap_ci, markdown_table, plot_summary, summarize


@pytest.mark.parametrize("name", ["greedy", "dla", "conflict_aware"])
def test_smoke_level0_metrics_are_consistent(name):
    rec = evaluate_episode(name, 0, seed=1)
    m = rec.metrics
    assert rec.controller == name and rec.level == "0" and rec.seed == 1
    assert m.n_trains == 7
    assert m.n_arrived + m.n_deadlocked + m.n_cancelled + m.n_in_transit == 7
    assert 0 <= m.success_rate <= 1
    assert m.elapsed_steps == m.max_episode_steps or m.n_arrived == 7
    assert math.isclose(m.normalized_reward, 1 + m.total_reward / (m.max_episode_steps * 7))


def test_dla_runs_through_flatland_actions_every_timestep():
    controller = make_controller("dla")
    sim = make_simulator(controller, 0, 2)
    assert sim.skip_steps is False
    metrics = run_episode(controller, sim)
    assert metrics.n_decisions == 0  # DLA never answers decision-level questions
    assert sim.done


def _same_metrics(a: dict, b: dict) -> list[str]:
    """The metric fields (everything but names, timing and revision) in which two records differ; NaN equals NaN."""
    skip = {"controller", "level", "seed", "wall_time_s", "git_rev"}
    return [k for k in a if k not in skip and not (a[k] == b[k] or (math.isnan(float(a[k])) and math.isnan(float(b[k]))))]


def test_same_episode_same_record():
    a = evaluate_episode("greedy", 0, seed=3).metrics.as_dict()
    b = evaluate_episode("greedy", 0, seed=3).metrics.as_dict()
    assert len(a) >= 16 and _same_metrics(a, b) == []


def test_evaluate_writes_each_episode_and_resumes(tmp_path):
    out = tmp_path / "ev.csv"
    rows = evaluate(["greedy"], [0], range(2), out, progress=False)
    assert [(r["controller"], r["level"], r["seed"]) for r in rows] == [("greedy", "0", 0), ("greedy", "0", 1)]
    with out.open() as f:
        assert next(csv.reader(f)) == RECORD_FIELDS
    # Rerun with one more seed: the two finished episodes are skipped, one is added.
    rows = evaluate(["greedy"], [0], range(3), out, progress=False)
    assert sorted(r["seed"] for r in rows) == [0, 1, 2]
    assert len(read_records(out)) == 3


def test_drop_records_removes_one_controller(tmp_path):
    out = tmp_path / "ev.csv"
    evaluate(["greedy", "random"], [0], range(2), out, progress=False)
    assert drop_records(out, "random") == 2
    assert [(r["controller"], r["seed"]) for r in read_records(out)] == [("greedy", 0), ("greedy", 1)]
    with out.open() as f:
        assert next(csv.reader(f)) == RECORD_FIELDS
    assert drop_records(out, "random") == 0 and drop_records(tmp_path / "none.csv", "greedy") == 0
    # The dropped episodes are evaluated again by the next run.
    assert len(evaluate(["greedy", "random"], [0], range(2), out, progress=False)) == 4


def test_evaluate_with_workers_matches_serial(tmp_path):
    serial = evaluate(["greedy"], [0], range(3), tmp_path / "a.csv", progress=False)
    parallel = evaluate(["greedy"], [0], range(3), tmp_path / "b.csv", workers=2, progress=False)
    key = lambda r: r["seed"]  # noqa: E731
    assert [r["seed"] for r in sorted(parallel, key=key)] == [0, 1, 2]
    for a, b in zip(sorted(serial, key=key), sorted(parallel, key=key)):
        assert _same_metrics(a, b) == []


def test_custom_controller_object_is_evaluated(tmp_path):
    ctrl = HierarchicalController(GreedyDispatcher(), GreedyRouter(), name="mine")
    rows = evaluate([ctrl], [0], [0], tmp_path / "c.csv", progress=False)
    assert rows[0]["controller"] == "mine"
    assert rows[0]["success_rate"] == evaluate_episode("greedy", 0, 0).metrics.success_rate


def test_bad_names_and_seeds(tmp_path):
    with pytest.raises(UnknownNameError, match="nope"):
        evaluate(["nope"], [0], [0], tmp_path / "x.csv", progress=False)
    with pytest.raises(UnknownNameError, match="level 9"):
        evaluate(["greedy"], [9], [0], tmp_path / "x.csv", progress=False)
    with pytest.raises(InvalidSeedError):
        evaluate(["greedy"], [0], [-1], tmp_path / "x.csv", progress=False)


def test_bootstrap_ci_exact_cases():
    assert bootstrap_ci([0.5, 0.5, 0.5]) == (0.5, 0.5, 0.5)
    mean, lo, hi = bootstrap_ci([0.0, 1.0] * 25)
    assert mean == 0.5 and lo < 0.5 < hi and lo > 0.3 and hi < 0.7
    assert all(math.isnan(v) for v in bootstrap_ci([float("nan")]))
    assert bootstrap_ci([1.0, float("nan"), 3.0])[0] == 2.0


def test_summary_does_not_depend_on_the_order_of_the_records(tmp_path):
    from sb3_flatland.reporting import SUMMARY_METRICS

    rng = np.random.default_rng(7)
    rows = [
        {"controller": c, "level": lv, "seed": s, **{m: float(rng.random()) for m in SUMMARY_METRICS}}
        for c in ("greedy", "pp") for lv in ("0", "1") for s in range(12)
    ]
    for r in rows[::5]:
        r["arrival_delay"] = float("nan")  # no arrival: left out of the delay
    path = tmp_path / "records.csv"

    def summary_of(rs):
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rs[0]))
            w.writeheader()
            w.writerows(rs)
        cells = {}
        for s in summarize(read_records(path)):
            cells[(s["level"], s["controller"])] = [s["n"]] + [s[f"{m}_{k}"] for m in SUMMARY_METRICS for k in ("mean", "lo", "hi")]
        return cells

    expected = summary_of(rows)
    for _ in range(3):
        shuffled = [rows[i] for i in rng.permutation(len(rows))]
        got = summary_of(shuffled)
        assert got.keys() == expected.keys()
        for key in expected:
            np.testing.assert_array_equal(got[key], expected[key], err_msg=str(key))  # exact, NaN == NaN


def test_summary_table_and_plot(tmp_path):
    rows = [
        {"controller": "b", "level": "1", "success_rate": 1.0, "deadlock_rate": 0.0, "cancelled_rate": 0.0, "arrival_delay": 2.0, "normalized_reward": 1.0, "stuck_rate": 0.0},
        {"controller": "b", "level": "1", "success_rate": 0.0, "deadlock_rate": 1.0, "cancelled_rate": 0.0, "arrival_delay": float("nan"), "normalized_reward": 0.5, "stuck_rate": 0.0},
        {"controller": "a", "level": "0", "success_rate": 0.5, "deadlock_rate": 0.0, "cancelled_rate": 0.5, "arrival_delay": 1.0, "normalized_reward": 0.9, "stuck_rate": 0.0},
    ]
    summary = summarize(rows)
    assert [(s["level"], s["controller"], s["n"]) for s in summary] == [("0", "a", 1), ("1", "b", 2)]
    assert summary[1]["success_rate_mean"] == 0.5
    assert summary[1]["arrival_delay_mean"] == 2.0  # NaN delay (no arrival) is left out
    table = markdown_table(summary)
    assert "| 1 | b | 2 | 0.50 [" in table
    png = plot_summary(summary, tmp_path / "fig.png")
    assert png.stat().st_size > 10_000
    from PIL import Image

    assert Image.open(png).size[0] > 1000


def test_render_gif(tmp_path):
    from PIL import Image

    from sb3_flatland.rendering import render_episode

    path = tmp_path / "ep.gif"
    m = render_episode(make_controller("greedy"), 0, 0, path, size=200)
    img = Image.open(path)
    # The start plus one frame per timestep, 200 ms each (PIL merges identical consecutive frames).
    total = 0
    for i in range(img.n_frames):
        img.seek(i)
        total += img.info["duration"]
    assert total == 200 * (m.elapsed_steps + 1)
    assert img.n_frames > m.elapsed_steps // 2
    assert m == evaluate_episode("greedy", 0, 0).metrics
    with pytest.raises(ValueError, match=".gif"):
        render_episode(make_controller("greedy"), 0, 0, tmp_path / "ep.png")


def test_conflict_aware_beats_greedy_on_level0_dev_seeds():
    """The heuristic exists to avoid head-on dispatches: fewer deadlocks than greedy over a few seeds."""
    greedy = [evaluate_episode("greedy", 0, s).metrics for s in range(100, 106)]
    aware = [evaluate_episode("conflict_aware", 0, s).metrics for s in range(100, 106)]
    assert np.mean([m.deadlock_rate for m in aware]) < np.mean([m.deadlock_rate for m in greedy])


def test_records_carry_git_revision_and_foreign_csv_is_refused(tmp_path):
    from sb3_flatland.errors import ResultsFileError
    from sb3_flatland.reporting import git_revision

    rows = evaluate(["greedy"], [0], [0], tmp_path / "r.csv", progress=False)
    assert rows[0]["git_rev"] == git_revision()
    foreign = tmp_path / "old.csv"
    foreign.write_text("controller,level,seed\ngreedy,0,0\n")
    with pytest.raises(ResultsFileError, match="other columns"):
        evaluate(["greedy"], [0], [1], foreign, progress=False)


def test_records_of_the_version_before_gain_the_new_columns(tmp_path):
    # A file written before the shield's columns existed: its rows are kept, the new columns empty there, the stuck
    # rate derived from the counts; new rows have every column.
    new = evaluate(["greedy"], [0], [0], tmp_path / "new.csv", progress=False)[0]
    old = tmp_path / "old.csv"
    legacy = [c for c in RECORD_FIELDS if c not in ("n_shield_holds", "stuck_rate")]
    with old.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=legacy, extrasaction="ignore")
        w.writeheader()
        w.writerow({**new, "seed": 7})
    rows = evaluate(["greedy"], [0], [0, 7], old, progress=False)
    with old.open() as f:
        assert next(csv.reader(f)) == RECORD_FIELDS
    by_seed = {r["seed"]: r for r in rows}
    assert sorted(by_seed) == [0, 7]  # seed 7 was already there: not run again
    assert math.isnan(by_seed[7]["n_shield_holds"]) and by_seed[0]["n_shield_holds"] == 0
    assert by_seed[7]["stuck_rate"] == by_seed[7]["n_in_transit"] / by_seed[7]["n_trains"]
