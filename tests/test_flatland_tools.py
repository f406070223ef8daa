"""Flatland's own tools on our episodes: our controllers as a ``flatland.core.policy.Policy`` run by Flatland's
``PolicyRunner``, their episodes written as Flatland ``Trajectory`` s and replayed by Flatland's
``TrajectoryEvaluator``, and envs saved by Flatland's ``RailEnvPersister`` as levels.

The replays check us with Flatland's code: its evaluator steps a fresh env with the trajectory's actions and asserts
every train's position at every step and the success rate. On top, each episode is also played the plain way
(``Simulator`` + ``run_episode``, no adapter), its env's positions recorded at every step, and those must equal the
trajectory's; our arrivals must be Flatland's, and our success / deadlock / cancelled counts must be what the replayed
env's final states and the trajectory's positions give.
"""

from __future__ import annotations

import hashlib
import pickle
import warnings
from pathlib import Path

import pytest
from flatland.envs.persistence import RailEnvPersister
from flatland.envs.rail_env_action import RailEnvActions
from flatland.envs.step_utils.states import TrainState
from flatland.evaluators.trajectory_evaluator import TrajectoryEvaluator
from flatland.trajectories.policy_runner import generate_trajectory_from_policy
from flatland.trajectories.trajectories import Trajectory

from sb3_flatland.analysis.flatland_runner import compare_episode
from sb3_flatland.commands.evaluate import main as evaluate_main
from sb3_flatland.commands.flatland_check import main as flatland_check_main
from sb3_flatland.controllers import FlatlandController
from sb3_flatland.controllers.flatland_policy import OBSERVATION_BUILDER, ControllerPolicy, run_flatland_episode
from sb3_flatland.errors import FlatlandPolicyError, LevelFileError, Sb3FlatlandError
from sb3_flatland.evaluation import episode_id, evaluate, evaluate_episode, make_simulator, run_episode
from sb3_flatland.levels import FileLevel, get_level, make_env
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

MODEL = "greedy+sb3_flatland/models/maze_routing.zip"  # the shipped learned router behind the greedy dispatcher

#: (controller, level, seed, shield): levels 0-2, every seed with malfunctions; one fractional-speed level.
CASES = [
    ("greedy", 0, 6, False),
    ("greedy", 2, 6, False),  # deadlocks and a cancelled train
    ("conflict_aware", 1, 0, False),
    ("conflict_aware", 2, 1, True),
    ("pp_decisions", 2, 1, False),
    ("pp_decisions", 0, 6, True),
    (MODEL, 1, 0, True),  # one learned case: loading and running the network is the slowest part of this file
    ("conflict_aware", "0-fractional", 1, False),  # speeds 1, 1/2, 1/3, 1/4
    ("dla", 0, 6, False),  # a Flatland-level controller: the adapter steps it at every timestep
]


def _plain_episode(spec: str, level, seed: int, options: SimOptions):
    """The episode played the plain way (no adapter), with every train's configuration after every env step.

    :return: ``(metrics, sim, positions)``, ``positions[t][h]`` the configuration of train ``h`` at timestep ``t``.
    """
    controller = make_controller(spec)
    env = make_env(level, seed)
    positions = {0: [a.current_configuration for a in env.agents]}
    step = env.step

    def recording_step(action_dict):  # test instrumentation of our own path: what the env was at each timestep
        out = step(action_dict)
        positions[env._elapsed_steps] = [a.current_configuration for a in env.agents]
        return out

    env.step = recording_step
    sim = Simulator(env, skip_steps=not isinstance(controller, FlatlandController), options=options)
    metrics = run_episode(controller, sim)
    return metrics, sim, positions


@pytest.mark.parametrize("spec,level,seed,shield", CASES, ids=lambda v: str(v).split("/")[-1])
def test_flatland_replays_our_trajectory(tmp_path, spec, level, seed, shield):
    options = SimOptions(shield=shield)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        record = evaluate_episode(spec, level, seed, options, trajectories=tmp_path)
        ep_id = episode_id(record.controller, record.level, seed)
        trajectory = Trajectory.load_existing(data_dir=tmp_path / ep_id, ep_id=ep_id)
        # Flatland's evaluator: a fresh env from the trajectory's saved env, stepped with its actions; it asserts
        # every position at every step and the success rate, and returns the env at the end.
        replayed = TrajectoryEvaluator(trajectory).evaluate(tqdm_kwargs={"disable": True})
        ours, sim, positions = _plain_episode(spec, level, seed, options)

    m = record.metrics
    assert m == ours  # the record written through Flatland's runner is the plain evaluation's
    n = m.n_trains
    # Positions: ours (the plain episode's env at every timestep) are the trajectory's, which Flatland replayed.
    table = trajectory.trains_positions
    flatland_positions = {(int(t), int(h)): p for t, h, p in zip(table["env_time"], table["agent_id"], table["position"])}
    assert max(t for t, _ in flatland_positions) == max(positions) == m.elapsed_steps
    for t, row in positions.items():
        if t == 0:
            continue  # Flatland's runner records the positions after each step
        assert [flatland_positions[t, h] for h in range(n)] == row, f"timestep {t}"
    # Arrivals and final states.
    assert [a.arrival_time for a in replayed.agents] == [a.arrival_time for a in sim.env.agents]
    assert [a.current_configuration for a in replayed.agents] == [a.current_configuration for a in sim.env.agents]
    assert [a.state for a in replayed.agents] == [a.state for a in sim.env.agents]
    done = [a.state == TrainState.DONE for a in replayed.agents]
    assert m.n_arrived == sum(done)
    assert m.success_rate == pytest.approx(float(trajectory.trains_arrived_lookup()["success_rate"]))
    # Cancelled: never on the map in Flatland's positions.
    never_on = [all(flatland_positions[t, h] is None for t in range(1, m.elapsed_steps + 1)) for h in range(n)]
    assert m.n_cancelled == sum(never_on)
    # Deadlocked: on the map at the end, not arrived, and never moved again in Flatland's positions after the step we
    # found them deadlocked at.
    dead = [h for h in range(n) if sim.deadlock_step[h] >= 0]
    assert m.n_deadlocked == len(dead)
    for h in dead:
        assert not done[h] and replayed.agents[h].current_configuration is not None
        since = int(sim.deadlock_step[h])
        assert {flatland_positions[t, h] for t in range(max(since, 1), m.elapsed_steps + 1)} == {
            replayed.agents[h].current_configuration}
    assert m.n_in_transit == n - m.n_arrived - m.n_deadlocked - m.n_cancelled
    # Flatland's normalised reward of the episode (its runner computes it from the rewards it collected) is ours.
    assert m.normalized_reward == pytest.approx(float(trajectory.trains_arrived_lookup()["normalized_reward"]))


# ------------------------------------------------------------------------------------------------------- the adapter
def test_policy_runner_through_the_adapter_gives_the_evaluation_metrics(tmp_path):
    """Flatland's runner on the env of (level, seed) through the adapter, a controller instance reused over two
    episodes (reset by the adapter at each), gives the plain evaluation's metrics both times."""
    controller = make_controller("conflict_aware")
    policy = ControllerPolicy(controller, SimOptions(shield=True))
    assert policy.name == "conflict_aware@shield"
    for seed in (0, 6):
        env = make_env(0, seed, obs_builder=OBSERVATION_BUILDER())
        run_flatland_episode(policy, env, tmp_path / str(seed), ep_id=f"s{seed}")
        expected = run_episode(make_controller("conflict_aware"),
                               make_simulator(controller, 0, seed, options=SimOptions(shield=True)))
        assert policy.metrics() == expected


@pytest.mark.parametrize("spec,shield", [("mcts(2,3):greedy", False), ("perturbed(0.1):conflict_aware", True), ("pp", False)])
def test_searches_perturbations_and_the_planner_agree_with_flatland(spec, shield):
    """A tree search (its roll-outs restore the twin), a perturbed controller (its own RNG) and the Flatland-level
    planner: every metric from Flatland's side equals the evaluation's, and Flatland's replay passes."""
    row = compare_episode(spec, 0, 6, SimOptions(shield=shield))
    assert row["differ"] == [] and row["replayed"]


def test_flatland_check_command(tmp_path):
    out = tmp_path / "check"
    assert flatland_check_main(["--controller", "greedy", "--levels", "0", "--seeds", "1", "--out", str(out),
                                "--csv", str(tmp_path / "rows.csv")]) == 0
    text = out.with_suffix(".md").read_text()
    assert "1 of 1 episodes identical" in text and "Command: `python scripts/flatland_check.py" in text
    assert len((tmp_path / "rows.csv").read_text().splitlines()) == 3  # header, ours, Flatland's


def test_adapter_refuses_what_it_cannot_follow(tmp_path):
    policy = ControllerPolicy(make_controller("greedy"))
    with pytest.raises(FlatlandPolicyError, match="not act"):
        policy.act(None)
    with pytest.raises(FlatlandPolicyError, match="before|not been asked"):
        policy.metrics()
    env = make_env(0, 1)  # Flatland's default observations, not the env
    with pytest.raises(FlatlandPolicyError, match="FullEnvObservation"):
        policy.act_many(env.get_agent_handles(), list(env._get_observations().values()))
    with pytest.raises(FlatlandPolicyError, match="FullEnvObservation"):
        run_flatland_episode(policy, env, tmp_path, "x")
    with pytest.raises(FlatlandPolicyError, match="shield"):
        ControllerPolicy(make_controller("dla"), SimOptions(shield=True))


def test_adapter_finds_an_env_that_left_its_simulator():
    """Flatland's env stepped with other actions than the policy's, or stepped without asking it, is refused with the
    train and the timestep named."""
    env = make_env(0, 0, obs_builder=OBSERVATION_BUILDER())
    policy = ControllerPolicy(make_controller("greedy"))
    handles = env.get_agent_handles()
    obs = env._get_observations()
    while True:  # follow the policy until some train is sent a move, then send it the other way
        actions = policy.act_many(handles, list(obs.values()))
        moving = [h for h, a in actions.items() if a != RailEnvActions.DO_NOTHING and env.agents[h].current_configuration is None]
        if moving:
            break
        obs, *_ = env.step(actions)
    actions[moving[0]] = RailEnvActions.DO_NOTHING  # the train the policy dispatches stays off the map
    obs, *_ = env.step(actions)
    with pytest.raises(FlatlandPolicyError, match=rf"train {moving[0]} stands at None"):
        policy.act_many(handles, list(obs.values()))

    env = make_env(0, 0, obs_builder=OBSERVATION_BUILDER())
    policy = ControllerPolicy(make_controller("greedy"))
    obs = env._get_observations()
    env.step(policy.act_many(handles, list(obs.values())))
    obs, *_ = env.step({})  # not asked
    with pytest.raises(FlatlandPolicyError, match="without asking"):
        policy.act_many(handles, list(obs.values()))


def test_flatlands_command_line_runs_a_spec_policy(tmp_path, monkeypatch):
    """``flatland-trajectory-generate-from-policy --policy sb3_flatland.evaluation.SpecPolicy`` on a saved env, then
    Flatland's evaluator on its trajectory: the episode of ``scripts/evaluate.py``."""
    path = tmp_path / "env.pkl"
    RailEnvPersister.save(make_env(1, 0), str(path))
    monkeypatch.setenv("SB3_FLATLAND_CONTROLLER", "conflict_aware")
    monkeypatch.setenv("SB3_FLATLAND_SHIELD", "1")
    out = tmp_path / "run"
    out.mkdir()
    generate_trajectory_from_policy.main(
        ["--data-dir", str(out), "--policy", "sb3_flatland.evaluation.SpecPolicy", "--obs-builder",
         f"{OBSERVATION_BUILDER.__module__}.{OBSERVATION_BUILDER.__name__}", "--env-path", str(path), "--ep-id", "ep",
         "--snapshot-interval", "0"], standalone_mode=False)
    trajectory = Trajectory.load_existing(data_dir=out, ep_id="ep")
    TrajectoryEvaluator(trajectory).evaluate(tqdm_kwargs={"disable": True})
    expected = evaluate_episode("conflict_aware", 1, 0, SimOptions(shield=True)).metrics
    assert float(trajectory.trains_arrived_lookup()["success_rate"]) == pytest.approx(expected.success_rate)


def test_evaluate_writes_trajectories(tmp_path):
    out = tmp_path / "ev"
    assert evaluate_main(["--controller", "greedy", "--levels", "0", "--seeds", "2", "--out", str(out),
                          "--trajectories", str(tmp_path / "traj"), "--no-progress"]) == 0
    for seed in (0, 1):
        ep_id = episode_id("greedy", "0", seed)
        trajectory = Trajectory.load_existing(data_dir=tmp_path / "traj" / ep_id, ep_id=ep_id)
        TrajectoryEvaluator(trajectory).evaluate(tqdm_kwargs={"disable": True})
    assert episode_id("greedy+a/b.zip", "2", 3) == "greedy+a_b.zip_L2_s3"


# ------------------------------------------------------------------------------------------------ levels from files
@pytest.mark.parametrize("level,seed", [(1, 0), ("0-fractional", 1)])
def test_a_saved_level_evaluates_to_the_generated_metrics(tmp_path, level, seed):
    path = tmp_path / "saved.pkl"
    RailEnvPersister.save(make_env(level, seed), str(path))
    lvl = get_level(str(path))
    assert isinstance(lvl, FileLevel) and lvl.n_trains == get_level(level).n_trains
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert lvl.sha256 == digest and lvl.name == f"{path}#{digest[:12]}"
    for spec in ("greedy", "conflict_aware"):
        assert evaluate_episode(spec, str(path), 0).metrics == evaluate_episode(spec, level, seed).metrics
    rows = evaluate(["greedy"], [str(path)], [0], tmp_path / "rec.csv", progress=False)
    assert [r["level"] for r in rows] == [lvl.name]  # the record names the file and its hash
    assert get_level(rows[0]["level"]) == lvl  # and resolves again


def test_bad_level_files_are_refused(tmp_path, capsys):
    good = tmp_path / "good.pkl"
    RailEnvPersister.save(make_env(0, 0), str(good))
    corrupt = tmp_path / "corrupt.pkl"
    corrupt.write_bytes(b"not a pickle at all")
    foreign = tmp_path / "foreign.pkl"
    foreign.write_bytes(pickle.dumps({"a": 1}))
    truncated = tmp_path / "truncated.mpk"
    truncated.write_bytes(b"\x93\x01")
    cases = {
        str(tmp_path / "missing.pkl"): "does not exist",
        str(corrupt): "cannot be read as a Flatland env",
        str(foreign): "not an env saved by Flatland",
        str(truncated): "cannot be read as a Flatland env",
        f"{good}#000000000000": "has changed",
    }
    for path, message in cases.items():
        with pytest.raises(LevelFileError, match=message) as info:
            get_level(path)
        assert isinstance(info.value, Sb3FlatlandError)
        assert path.split("#")[0] in str(info.value)
        with pytest.raises(SystemExit) as exit_info:
            evaluate_main(["--level", path, "--seeds", "1", "--out", str(tmp_path / "ev"), "--no-progress"])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err and "Traceback" not in err
    # A file level holds one episode: more than one seed is refused by the command line.
    with pytest.raises(SystemExit) as exit_info:
        evaluate_main(["--level", str(good), "--out", str(tmp_path / "ev"), "--no-progress"])
    assert exit_info.value.code == 2 and "--seeds 1" in capsys.readouterr().err
    # A file's trains run at its own speeds.
    with pytest.raises(SystemExit) as exit_info:
        evaluate_main(["--level", str(good), "--seeds", "1", "--speed-profile", "fractional", "--out", str(tmp_path / "ev")])
    assert exit_info.value.code == 2
    # A file that changes after it was resolved is refused when its env is built.
    lvl = get_level(str(good))
    RailEnvPersister.save(make_env(0, 1), str(good))
    with pytest.raises(LevelFileError, match="has changed"):
        make_env(lvl, 0)
