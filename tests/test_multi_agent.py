"""The PettingZoo parallel env: PettingZoo's own API and seeding tests, the evaluator's metrics for any controller,
the agents, masks and rewards of hand-made rails, and its errors."""

from __future__ import annotations

import numpy as np
import pytest
import rails
from pettingzoo.test import parallel_api_test, parallel_seed_test
from rails import E, W, Train, build_env

from sb3_flatland.registry import make_controller
from sb3_flatland.envs import multi_agent
from sb3_flatland.envs.multi_agent import DISPATCH, IDLE, TrainsParallelEnv
from sb3_flatland.sim.rewards import GlobalReward
from sb3_flatland.errors import InvalidActionError, UnknownNameError
from sb3_flatland.evaluation import evaluate_episode
from sb3_flatland.sim.options import SimOptions


@pytest.mark.parametrize("options", [{}, {"shield": True}, {"decision_set": "decision_points"}])
def test_pettingzoo_parallel_api(options):
    parallel_api_test(TrainsParallelEnv(0, **options), num_cycles=1000)


def test_pettingzoo_seeding():
    parallel_seed_test(lambda: TrainsParallelEnv(1, masked_action="default"))


def play(env: TrainsParallelEnv, spec: str, seed: int):
    """One episode driven by a controller: its answers for the pending trains, 0 for the others."""
    obs, infos = env.reset(seed=seed)
    controller = make_controller(spec)
    controller.reset(env.sim)
    total, steps = 0.0, []
    while env.agents:
        pending = env.sim.pending
        assert sorted(a for a, o in obs.items() if o["layer"] != IDLE) == sorted(f"train_{d.handle}" for d in pending)
        actions = {f"train_{h}": a for h, a in controller.act(env.sim, pending).items()}
        obs, rewards, terminated, truncated, infos = env.step({a: actions.get(a, 0) for a in env.agents})
        assert len(set(rewards.values())) == 1  # the global reward, the same for every agent present
        total += next(iter(rewards.values()))
        steps.append((terminated, truncated))
    return next(iter(infos.values()))["metrics"], total, steps


@pytest.mark.parametrize("spec", ["greedy", "conflict_aware", "pp_decisions"])
@pytest.mark.parametrize("level", [0, 1, 2])
def test_an_episode_through_the_env_has_the_evaluators_metrics(spec, level):
    metrics, _, _ = play(TrainsParallelEnv(level), spec, seed=3)
    assert metrics == evaluate_episode(spec, level, 3).metrics.as_dict()


def test_under_the_shield_too():
    metrics, _, _ = play(TrainsParallelEnv(2, shield=True), "conflict_aware", seed=4)
    assert metrics == evaluate_episode("conflict_aware", 2, 4, SimOptions(shield=True)).metrics.as_dict()


def test_the_rewards_add_up_to_the_episode_return_and_every_train_ends_once():
    env = TrainsParallelEnv(1)
    metrics, total, steps = play(env, "greedy", seed=2)
    m = env.sim.metrics()
    arrivals = np.array([a.arrival_time for a in env.sim.env.agents if a.arrival_time is not None])
    delay = float(np.maximum(0, arrivals - env.sim.latest_arrival[[a.arrival_time is not None for a in env.sim.env.agents]]).sum())
    # The first reward collected after reset holds what the simulator accrued before the first decision, so the
    # episode's rewards sum to its return exactly.
    assert total == pytest.approx(GlobalReward.episode_return(m, env.reward_config, delay), abs=1e-9)
    ended = [a for term, trunc in steps for a in term if term[a] or trunc[a]]
    assert sorted(ended) == sorted(env.possible_agents)  # each train terminated or truncated exactly once


STANDOFF = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]  # the two ends of the single track


@pytest.fixture
def standoff(monkeypatch):
    """The env's level replaced by the hand-made single track with two trains facing each other (a real Flatland
    ``RailEnv``; only its source swapped, as in tests/test_view_masks.py)."""
    monkeypatch.setattr(multi_agent, "make_env", lambda level, seed: build_env(rails.single_track(), STANDOFF, 60))


def _layers_and_masks(obs):
    return {a: (int(o["layer"]), o["action_mask"].tolist()) for a, o in obs.items()}


def test_under_the_shield_one_train_waits_until_the_other_has_crossed(standoff):
    # Both ask at step 1; train 0 (served first) is committed to the whole track, so train 1 may only wait, and train
    # 0 runs with no decision (no switch on the line): dispatched at 1, on its start cell at 2, 7 cells, arrives at 9.
    env = TrainsParallelEnv(0, shield=True)
    obs, _ = env.reset(seed=0)
    assert env.possible_agents == env.agents == ["train_0", "train_1"] and env.sim.elapsed_steps == 1
    assert _layers_and_masks(obs) == {"train_0": (DISPATCH, [1, 1, 0]), "train_1": (DISPATCH, [0, 1, 0])}
    obs, rewards, term, trunc, _ = env.step({"train_0": 0, "train_1": 1})
    seen = []
    while env.sim.elapsed_steps < 9:
        assert _layers_and_masks(obs) == {"train_0": (IDLE, [1, 0, 0]), "train_1": (DISPATCH, [0, 1, 0])}
        seen.append(env.sim.elapsed_steps)
        obs, rewards, term, trunc, _ = env.step({"train_0": 0, "train_1": 1})
    assert seen == list(range(2, 9))  # one env step per timestep: train 1 is asked at each
    assert term == {"train_0": True, "train_1": False} and env.agents == ["train_1"]  # train 0 arrived at 9
    assert _layers_and_masks(obs)["train_1"] == (DISPATCH, [1, 1, 0])
    obs, rewards, term, trunc, infos = env.step({"train_1": 0})
    assert term == {"train_1": True} and env.agents == []  # no decision on the way: the next step is its arrival
    assert [a.arrival_time for a in env.sim.env.agents] == [9, 17] and infos["train_1"]["metrics"]["success_rate"] == 1.0


def test_unshielded_both_go_and_end_deadlocked(standoff):
    env = TrainsParallelEnv(0)
    obs, _ = env.reset(seed=0)
    assert _layers_and_masks(obs) == {"train_0": (DISPATCH, [1, 1, 0]), "train_1": (DISPATCH, [1, 1, 0])}
    obs, rewards, term, trunc, infos = env.step({"train_0": 0, "train_1": 0})
    while env.agents:
        assert all(layer == IDLE for layer, _ in _layers_and_masks(obs).values())
        obs, rewards, term, trunc, infos = env.step({a: 0 for a in env.agents})
    assert term == {"train_0": True, "train_1": True} and (env.sim.deadlock_step >= 0).all()
    assert infos["train_0"]["metrics"]["deadlock_rate"] == 1.0


def test_bad_actions_and_options_are_specific_errors():
    env = TrainsParallelEnv(0)
    obs, _ = env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="has a pending dispatch decision and no action"):
        env.step({})
    with pytest.raises(InvalidActionError, match="not allowed"):
        env.step({a: 2 for a in env.agents})  # 2 is no dispatch action
    with pytest.raises(InvalidActionError, match="is not an integer"):
        env.step({a: "go" for a in env.agents})
    with pytest.raises(ValueError, match="render_mode"):
        TrainsParallelEnv(0, render_mode="human")
    with pytest.raises(ValueError, match="masked_action"):
        TrainsParallelEnv(0, masked_action="skip")
    with pytest.raises(UnknownNameError, match="unknown decision set 'junctions'"):
        TrainsParallelEnv(0, decision_set="junctions")
    with pytest.raises(UnknownNameError, match="unknown mapf_layout 'grid'"):
        TrainsParallelEnv(0, mapf_layout="grid")
    env.reset(seed=0)
    while env.agents:
        env.step({a: 0 for a in env.agents})
    with pytest.raises(RuntimeError, match="the episode is over; call reset"):
        env.step({})


def test_render_returns_a_frame():
    env = TrainsParallelEnv(0, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] in (3, 4) and frame.dtype == np.uint8
    assert TrainsParallelEnv(0).render() is None


# ------------------------------------------------------------------------------------------- per-train credit
MIXED = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1)), Train((1, 1), E, (1, 8), latest_arrival=7)]


def _play_all_go(env):
    """Release every train at once and run to the end; per agent, its (env step, reward) and the env step it ended at
    (``(step, terminated)``)."""
    obs, _ = env.reset(seed=0)
    rewards, ended = {a: [] for a in env.possible_agents}, {}
    k = 0
    while env.agents:
        obs, r, term, trunc, _ = env.step({a: 0 for a in env.agents})
        for a, v in r.items():
            rewards[a].append((k, v))
            if term[a] or trunc[a]:
                ended[a] = (k, term[a])
        k += 1
    return rewards, ended


def test_per_train_credit_pays_each_train_its_own_arrival_and_deadlock(monkeypatch):
    # Row 0: trains 0 (east) and 1 (west) meet head-on and deadlock; row 1: train 2 arrives on (1, 8) at
    # 1 + 1 + 7 = 9, two steps after its latest arrival 7. Own terms only (global_share 0): train 2 is paid
    # arrival - delay * 2 / T_max = 1 - 0.5 * 2 / 60, trains 0 and 1 -1 each for their deadlock, and nothing else,
    # each in the env step that terminates it. (After the release no train has a decision again, so the env runs on
    # to the end within its first step.)
    monkeypatch.setattr(multi_agent, "make_env", lambda level, seed: build_env(rails.two_tracks(), MIXED, 60))
    env = TrainsParallelEnv(0, reward={"credit": "train", "global_share": 0, "delay": 0.5})
    rewards, ended = _play_all_go(env)
    assert [a.arrival_time for a in env.sim.env.agents] == [None, None, 9] and (env.sim.deadlock_step[:2] >= 0).all()
    assert ended == {"train_0": (0, True), "train_1": (0, True), "train_2": (0, True)}
    paid = {a: [(k, v) for k, v in rs if v != 0] for a, rs in rewards.items()}
    assert paid == {"train_0": [(0, -1.0)], "train_1": [(0, -1.0)], "train_2": [(0, pytest.approx(1 - 0.5 * 2 / 60))]}
    # The same trains, the global reward: every train is paid the same share of everything.
    glob = TrainsParallelEnv(0, reward={"delay": 0.5, "flatland": 0})
    rewards, _ = _play_all_go(glob)
    assert {a: [v for _, v in rs] for a, rs in rewards.items()} == {
        a: [pytest.approx((1 - 0.5 * 2 / 60 - 2) / 3)] for a in rewards}


def _rewards_per_step(env: TrainsParallelEnv, spec: str, seed: int) -> list[dict]:
    """One episode driven by ``spec``; every step's rewards."""
    obs, _ = env.reset(seed=seed)
    controller = make_controller(spec)
    controller.reset(env.sim)
    out = []
    while env.agents:
        actions = {f"train_{h}": a for h, a in controller.act(env.sim, env.sim.pending).items()}
        obs, rewards, *_ = env.step({a: actions.get(a, 0) for a in env.agents})
        out.append(rewards)
    return out


def test_per_train_terms_add_up_to_the_global_terms_and_the_share_is_the_global_reward():
    config = {"flatland": 0, "delay": 0.3, "cancellation": 0.2}
    glob = _rewards_per_step(TrainsParallelEnv(1, reward=config), "greedy", 2)
    own_env = TrainsParallelEnv(1, reward={**config, "credit": "train", "global_share": 0})
    own = _rewards_per_step(own_env, "greedy", 2)
    shared = _rewards_per_step(TrainsParallelEnv(1, reward={**config, "credit": "train", "global_share": 0.5}), "greedy", 2)
    m = own_env.sim.metrics()
    assert m.n_deadlocked > 0 and m.n_arrived > 0  # every term is exercised
    assert len(glob) == len(own) == len(shared)
    for g, o, s in zip(glob, own, shared):
        (g_step,) = set(g.values())
        assert set(o) == set(s) == set(g)
        for a in o:
            assert s[a] == pytest.approx(o[a] + 0.5 * g_step, abs=1e-12)
    # Summed over the trains and the episode, the own terms are n times the global reward (flatland weight 0).
    n = own_env.sim.n_trains
    total_global = sum(next(iter(g.values())) for g in glob)
    assert sum(sum(o.values()) for o in own) == pytest.approx(n * total_global, abs=1e-9)
    assert total_global != 0


def test_per_train_progress_pays_the_whole_start_distance_to_an_arriving_train(monkeypatch):
    # Train 2 runs 7 cells from (1, 1) to (1, 8): its progress rewards sum to 1; the deadlocked trains 0 and 1 came
    # part of the way (they met in the middle of the line).
    monkeypatch.setattr(multi_agent, "make_env", lambda level, seed: build_env(rails.two_tracks(), MIXED, 60))
    env = TrainsParallelEnv(0, reward={"credit": "train", "global_share": 0, "arrival": 0, "deadlock": 0, "progress": 1})
    rewards, _ = _play_all_go(env)
    totals = {a: sum(v for _, v in rs) for a, rs in rewards.items()}
    assert totals["train_2"] == pytest.approx(1.0)
    assert 0 < totals["train_0"] < 1 and 0 < totals["train_1"] < 1


def test_bad_credits_are_refused():
    with pytest.raises(ValueError, match="credit"):
        TrainsParallelEnv(0, reward={"credit": "mine"})
    with pytest.raises(ValueError, match="unknown reward"):
        TrainsParallelEnv(0, reward={"credits": "train"})
