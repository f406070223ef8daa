"""The committed results reproduce from the committed code and checkpoints: a seeded random sample of every records
file's rows, at least ``SAMPLE`` per controller family, re-run and compared on every metric."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from sb3_flatland.evaluation import _evaluate_task, evaluate_episode, read_records, split_controller_name
from sb3_flatland.parallel import init_worker, run_tasks
from sb3_flatland.reporting import method_family
from sb3_flatland.sim.options import SimOptions

RESULTS = Path(__file__).resolve().parent.parent / "results"
METRICS = ("success_rate", "deadlock_rate", "cancelled_rate", "arrival_delay", "normalized_reward", "n_decisions")


#: Rows sampled per (records file, controller family).
SAMPLE = 5
#: The sample is drawn among a family's cheapest rows by recorded wall time (at least this many of them, or all those
#: under CHEAP_S), so that it fits CI's time; the levels still vary (level-4 heuristic episodes take a fraction of a
#: second).
POOL, CHEAP_S = 20, 1.0
#: Records files that are not per-episode records.
NOT_EPISODES = {"joint_probe.csv": "one row per probe arm", "speed_impact.csv": "timetable curves"}
#: Models that records name where they were trained or first kept, and that the repository holds elsewhere now (`make
#: joint_probe` copies the clone; the shipped maze models moved from results/maze/ into the package, sb3_flatland.models).
COMMITTED_AS = {"logs/probe/bc/joint_edges_recovering_1/timestep.zip": "results/joint_ppo/clone.zip",
                "results/maze/dispatch.zip": "sb3_flatland/models/maze_dispatch.zip",
                "results/maze/routing.zip": "sb3_flatland/models/maze_routing.zip"}
RECORD_FILES = sorted(p.name for p in RESULTS.glob("*.csv") if p.name not in NOT_EPISODES)


def sampled_rows(name: str) -> list[dict]:
    """``SAMPLE`` rows per controller family of ``results/NAME``, drawn by a generator seeded with the file's name."""
    by_family: dict[str, list[dict]] = {}
    for r in read_records(RESULTS / name):
        by_family.setdefault(method_family(split_controller_name(r["controller"])[0]), []).append(r)
    out = []
    for family, rows in sorted(by_family.items()):
        rows = sorted(rows, key=lambda r: (float(r["wall_time_s"]), r["controller"], r["level"], r["seed"]))
        pool = rows[:max(POOL, sum(float(r["wall_time_s"]) <= CHEAP_S for r in rows))]
        out += random.Random(f"{name}:{family}").sample(pool, min(SAMPLE, len(pool)))
    return out


def _task(row: dict) -> tuple:
    spec, options = split_controller_name(row["controller"])
    for trained, committed in COMMITTED_AS.items():
        spec = spec.replace(trained, committed)
    return (spec, row["level"], row["seed"], options)


@pytest.fixture(scope="module")
def reproduced() -> dict[tuple, dict]:
    """Every sampled row re-run on two worker processes of one torch thread each (as the evaluator runs them; with
    torch's default threads two workers took twice as long as one): ``{(file, controller, level, seed): metrics}``."""
    wanted: dict[tuple, list[tuple]] = {}  # a row of two files (the same controller, level, seed) runs once
    cost: dict[tuple, float] = {}  # recorded wall time: the longest first keeps both workers busy to the end
    for name in RECORD_FILES:
        for r in sampled_rows(name):
            wanted.setdefault(_task(r), []).append((name, r["controller"], r["level"], r["seed"]))
            cost[_task(r)] = float(r["wall_time_s"])
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(RESULTS.parent)  # the specs name checkpoints relative to the repository
        for rec in run_tasks(_evaluate_task, list(wanted), workers=2, initializer=init_worker, order=lambda t: -cost[t]):
            spec, options = split_controller_name(rec.controller)
            for key in wanted[(spec, rec.level, rec.seed, options)]:
                out[key] = rec.metrics.as_dict()
    return out


def test_the_sample_covers_every_family_of_every_records_file():
    for name in RECORD_FILES:
        rows = read_records(RESULTS / name)
        families = {method_family(split_controller_name(r["controller"])[0]) for r in rows}
        sample = sampled_rows(name)
        keys = [(r["controller"], r["level"], r["seed"]) for r in sample]
        assert keys == [(r["controller"], r["level"], r["seed"]) for r in sampled_rows(name)]  # seeded
        assert len(set(keys)) == len(keys)
        for family in families:
            assert sum(method_family(split_controller_name(r["controller"])[0]) == family for r in sample) >= SAMPLE, (name, family)


@pytest.mark.parametrize("name", RECORD_FILES)
def test_sampled_rows_reproduce(name, reproduced):
    for r in sampled_rows(name):
        m = reproduced[(name, r["controller"], r["level"], r["seed"])]
        for k in METRICS:
            assert _same(float(r[k]), float(m[k])), (name, r["controller"], r["level"], r["seed"], k, r[k], m[k])


def _row(rows, controller, level, seed):
    (row,) = [r for r in rows if r["controller"] == controller and r["level"] == str(level) and r["seed"] == seed]
    return row


def _same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.parametrize("seed", [0, 13])
def test_trained_routing_agent_rows_reproduce_from_the_committed_checkpoint(seed):
    rows = read_records(RESULTS / "routing_level1" / "evaluation.csv")
    (trained,) = {r["controller"] for r in rows if r["controller"] != "greedy+greedy"}
    row = _row(rows, trained, 1, seed)
    # The run folder's evaluation was made at training time, before holding decisions existed: the paper's set.
    m = evaluate_episode(f"greedy+{RESULTS / 'routing_level1' / 'best_model.zip'}", 1, seed, SimOptions("decision_points")).metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


def test_the_shipped_maze_agent_carries_its_training_settings():
    from sb3_flatland.registry import make_controller
    from sb3_flatland.controllers.guarded import GuardedDispatcher
    from sb3_flatland.models import model_path
    from sb3_flatland.training.sb3 import checkpoint_decision_set

    maze = make_controller("maze")
    assert isinstance(maze.dispatcher, GuardedDispatcher)  # validated, and so shipped, within the dispatch guard
    assert maze.router.mapf_layout == "look_through"
    for layer in ("dispatch", "routing"):
        assert checkpoint_decision_set(model_path(f"maze_{layer}")) == "signals"
        assert (RESULTS / "maze" / f"{layer}_command.txt").exists() and (RESULTS / "maze" / f"{layer}_curve.md").exists()


@pytest.mark.parametrize("seed", [0, 21])
def test_the_tuned_routing_agent_rows_reproduce_from_its_committed_model(seed):
    controller = "greedy+results/optuna/routing_ppo_tpe_best_model.zip"
    row = _row(read_records(RESULTS / "optuna" / "routing_ppo_tpe_test.csv"), controller, 1, seed)
    m = evaluate_episode(controller.replace("results/", f"{RESULTS}/"), 1, seed).metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


def test_joint_student_rows_reproduce_from_the_committed_checkpoint():
    # The run's evaluation names the model where it was trained (logs/); the same file is committed.
    rows = read_records(RESULTS / "joint_ppo" / "evaluation.csv")
    (name,) = {r["controller"] for r in rows if r["controller"].endswith("best_model.zip")}
    row = _row(rows, name, 2, 4)
    m = evaluate_episode(str(RESULTS / "joint_ppo" / "best_model.zip"), 2, 4).metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])
