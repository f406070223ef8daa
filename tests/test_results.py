"""The committed results reproduce from the committed code and checkpoint (a sample of their rows)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sb3_flatland.evaluation import evaluate_episode, read_records, split_controller_name

RESULTS = Path(__file__).resolve().parent.parent / "results"
METRICS = ("success_rate", "deadlock_rate", "cancelled_rate", "arrival_delay", "normalized_reward", "n_decisions")


def _row(rows, controller, level, seed):
    (row,) = [r for r in rows if r["controller"] == controller and r["level"] == str(level) and r["seed"] == seed]
    return row


def _same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.parametrize("controller, level, seed", [("greedy", 0, 0), ("conflict_aware", 2, 5), ("dla", 1, 3), ("greedy", 4, 7)])
def test_baseline_rows_reproduce(controller, level, seed):
    row = _row(read_records(RESULTS / "baselines.csv"), controller, level, seed)
    m = evaluate_episode(controller, level, seed).metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


@pytest.mark.parametrize("seed", [0, 13])
def test_trained_routing_agent_rows_reproduce_from_the_committed_checkpoint(seed):
    rows = read_records(RESULTS / "routing_level1" / "evaluation.csv")
    (trained,) = {r["controller"] for r in rows if r["controller"] != "greedy+greedy"}
    row = _row(rows, trained, 1, seed)
    # The run folder's evaluation was made at training time, before holding decisions existed: the paper's set.
    m = evaluate_episode(f"greedy+{RESULTS / 'routing_level1' / 'best_model.zip'}", 1, seed, "decision_points").metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


def _learned_controllers() -> list[str]:
    rows = read_records(RESULTS / "learned_baselines.csv")
    return sorted({r["controller"] for r in rows})


@pytest.mark.parametrize("controller", _learned_controllers())
def test_learned_baseline_rows_reproduce_from_the_committed_checkpoints(controller):
    # Specs name checkpoints relative to the repository root; evaluate from anywhere.
    spec, options = split_controller_name(controller.replace("results/", f"{RESULTS}/"))
    rows = read_records(RESULTS / "learned_baselines.csv")
    for level, seed in ((0, 3), (1, 0)):
        row = _row(rows, controller, level, seed)
        m = evaluate_episode(spec, level, seed, **options.simulator_kwargs()).metrics.as_dict()
        for k in METRICS:
            assert _same(float(row[k]), float(m[k])), (controller, level, seed, k, row[k], m[k])


@pytest.mark.parametrize("controller", ["pp_decisions", "pp_decisions@single_signals", "pp_decisions@decision_points", "pp_decisions@every_cell"])
def test_pp_decisions_rows_reproduce(controller):
    # An episode whose first plan cancels nobody: the time-bounded LNS then has nothing to do, so the row is exact
    # on any machine.
    from sb3_flatland.controllers import PPDecisionController
    from sb3_flatland.sim.simulator import Simulator

    spec, options = split_controller_name(controller)
    decision_set = options.decision_set
    rows = [r for r in read_records(RESULTS / "pp_decisions.csv")
            if r["controller"] == controller and r["level"] == "1" and r["n_malfunctions"] > 0]
    for row in rows:
        probe = PPDecisionController()
        probe.reset(Simulator.from_level(1, row["seed"], decision_set=decision_set))
        if probe.planner.stats.get("lns_iterations", 0) == 0:
            break
    else:
        pytest.fail("no level-1 episode without LNS work to compare")
    m = evaluate_episode(spec, 1, row["seed"], decision_set).metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


@pytest.mark.parametrize("controller, level, seed", [("greedy@shield", 2, 5), ("conflict_aware@shield", 4, 7),
                                                     ("random@shield", 3, 1), ("pp_decisions@shield", 0, 2)])
def test_shield_rows_reproduce(controller, level, seed):
    row = _row(read_records(RESULTS / "shield.csv"), controller, level, seed)
    spec, options = split_controller_name(controller)
    m = evaluate_episode(spec, level, seed, shield=options.shield).metrics.as_dict()
    for k in METRICS + ("stuck_rate", "n_shield_holds"):
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


def test_the_shipped_maze_agent_carries_its_training_settings():
    from sb3_flatland.controllers import make_controller
    from sb3_flatland.controllers.guarded import GuardedDispatcher
    from sb3_flatland.training.sb3 import checkpoint_decision_set

    maze = make_controller("maze")
    assert isinstance(maze.dispatcher, GuardedDispatcher)  # validated, and so shipped, within the dispatch guard
    assert maze.router.mapf_layout == "look_through"
    for layer in ("dispatch", "routing"):
        assert checkpoint_decision_set(RESULTS / "maze" / f"{layer}.zip") == "signals"
        assert (RESULTS / "maze" / f"{layer}_command.txt").exists() and (RESULTS / "maze" / f"{layer}_curve.md").exists()


@pytest.mark.parametrize("level, seed", [(1, 3), (3, 7)])
def test_maze_rows_reproduce_from_the_committed_checkpoints(level, seed):
    row = _row(read_records(RESULTS / "maze_agent.csv"), "maze", level, seed)
    m = evaluate_episode("maze", level, seed).metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


REFINED = "guarded:results/maze_mcts/dispatch.zip+results/maze_mcts/routing.zip"
REFINED_L13 = "guarded:results/maze_mcts_l13/dispatch.zip+results/maze_mcts_l13/routing.zip"
RECIPE = "results/paper_recipe/dispatch.zip+results/paper_recipe/routing.zip"


@pytest.mark.parametrize("file, controller, level, seed", [
    ("mcts_agents.csv", REFINED, 1, 4), ("mcts_agents.csv", RECIPE, 2, 9), ("mcts_online.csv", "mcts(2,10,0.9):maze", 0, 3),
    ("mcts_agents.csv", REFINED_L13, 2, 5),
    # Recorded at a491597, before the search replayed repeated timesteps: replaying gives the same episode.
    ("mcts_online_L34.csv", "mcts(2,10,0.9):maze", 3, 2),
])
def test_mcts_issue_rows_reproduce_from_the_committed_checkpoints(file, controller, level, seed, monkeypatch):
    monkeypatch.chdir(RESULTS.parent)  # the specs name the checkpoints relative to the repository
    row = _row(read_records(RESULTS / file), controller, level, seed)
    m = evaluate_episode(controller, level, seed).metrics.as_dict()
    for k in METRICS:
        assert _same(float(row[k]), float(m[k])), (k, row[k], m[k])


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
