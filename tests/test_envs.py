"""The Gymnasium views: API conformance, shapes, masks, reward accounting, determinism, short training runs."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sb3_flatland  # noqa: F401  (registers the env ids)
from sb3_flatland.controllers import GreedyDispatcher, PolicyController

from sb3_flatland.envs import DispatchView, GlobalReward, MonolithicView, RewardConfig, RoutingView
from sb3_flatland.errors import EpisodeFinishedError, InvalidActionError, PartnerModelError, UnknownNameError
from sb3_flatland.evaluation import evaluate_episode
from sb3_flatland.observations.mapf import N_FEATURES, N_ROWS
from sb3_flatland.observations.monolithic import N_MONOLITHIC
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.monolithic_actions import flatland_mask

VIEWS = [DispatchView, RoutingView, MonolithicView]


class _MaskedSampling(gym.Wrapper):
    """Lets gymnasium's checker sample only allowed actions (it knows nothing of masks)."""

    def __init__(self, env):
        super().__init__(env)
        outer = self

        class MaskedDiscrete(gym.spaces.Discrete):
            def sample(self, mask=None, probability=None):
                return super().sample(mask=outer.env.action_masks().astype(np.int8))

        self.action_space = MaskedDiscrete(env.action_space.n)


def _play(env, policy="first", seed=0, max_steps=100_000):
    """Run one episode; return (rewards, infos, final info)."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    rewards, infos = [], [info]
    for _ in range(max_steps):
        mask = env.action_masks()
        a = int(np.flatnonzero(mask)[0]) if policy == "first" else int(rng.choice(np.flatnonzero(mask)))
        obs, r, term, trunc, info = env.step(a)
        assert env.observation_space.contains(obs), "observation outside the space"
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            return rewards, infos, info
    raise AssertionError("episode did not end")


@pytest.mark.parametrize("view", VIEWS)
def test_check_env(view):
    env = _MaskedSampling(view(level=0, seed_range=(1000, 1010)))
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("env_id, n_actions", [("sb3_flatland/Dispatch-v0", 2), ("sb3_flatland/Routing-v0", 3), ("sb3_flatland/Monolithic-v0", 5)])
def test_registered_ids(env_id, n_actions):
    env = gym.make(env_id, level=0)
    assert env.action_space.n == n_actions
    env.reset(seed=0)
    assert env.unwrapped.action_masks().shape == (n_actions,)


def test_observation_shapes_and_dtypes():
    d = DispatchView(level=0)
    obs, _ = d.reset(seed=0)
    assert set(obs) == {"global", "conflicts", "active_mask"}
    assert obs["global"].shape == (5,) and obs["global"].dtype == np.float32
    assert obs["conflicts"].shape == (80, 2, 3) and obs["conflicts"].dtype == np.float32
    assert obs["active_mask"].shape == (80,)
    r = RoutingView(level=0)
    obs, _ = r.reset(seed=0)
    assert obs.shape == (N_ROWS, N_FEATURES) == (3, 53) and obs.dtype == np.float32
    assert obs[0, 0] == 1.0  # row 0 is the deciding train, present
    m = MonolithicView(level=0)
    obs, _ = m.reset(seed=0)
    assert obs.shape == (N_MONOLITHIC,) == (66,) and obs.dtype == np.float32
    assert obs[53:60].sum() == 1.0  # one-hot train state


@pytest.mark.parametrize("view", VIEWS)
def test_masks_agree_with_the_simulator(view):
    env = view(level=1)
    env.reset(seed=3)
    for _ in range(200):
        decision = env._queue[0]
        assert decision in env.sim.pending
        expected = flatland_mask(env.sim, decision) if view is MonolithicView else decision.mask
        assert np.array_equal(env.action_masks(), expected)
        assert decision.kind in env.kinds
        _, _, term, _, _ = env.step(int(np.flatnonzero(env.action_masks())[-1]))
        if term:
            break


@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("weights", [None, {"flatland": 0.5, "arrival": 2.0, "delay": 1.0, "deadlock": 3.0, "cancellation": 1.5}])
def test_episode_rewards_sum_to_the_global_return(view, weights):
    env = view(level=1, reward=weights)
    rewards, _, final = _play(env, policy="random", seed=5)
    cfg = RewardConfig.from_dict(weights)
    agents = env.sim.env.agents
    delay = sum(max(0, a.arrival_time - a.latest_arrival) for a in agents if a.arrival_time is not None)
    expected = GlobalReward.episode_return(env.sim.metrics(), cfg, delay)
    assert math.isclose(sum(rewards), expected, rel_tol=1e-9, abs_tol=1e-9)
    assert math.isclose(final["episode_return"], expected, rel_tol=1e-9, abs_tol=1e-9)


def test_routing_view_with_greedy_actions_reproduces_the_greedy_controller():
    env = RoutingView(level=1, seeds=[4], partner="greedy")
    _, _, final = _play(env, policy="first")
    assert final["metrics"] == evaluate_episode("greedy", 1, 4).metrics.as_dict()
    # SB3's eval callbacks read the episode's success from here (``successes`` in evaluations.npz).
    assert final["is_success"] == final["metrics"]["success_rate"]
    # The simulator steps behind the decisions: the greedy episode's own length; the next episode starts counting on.
    assert env.simulated_steps == final["metrics"]["elapsed_steps"] > 0
    env.reset()
    assert env.simulated_steps == final["metrics"]["elapsed_steps"] + env.sim.elapsed_steps


@pytest.mark.parametrize("view", VIEWS)
def test_same_seed_same_trajectory(view):
    a = _play(view(level=1), policy="random", seed=11)
    b = _play(view(level=1), policy="random", seed=11)
    assert a[0] == b[0]
    assert [i["handle"] for i in a[1]] == [i["handle"] for i in b[1]]
    assert [i["level_seed"] for i in a[1]][0] == [i["level_seed"] for i in b[1]][0] >= 1000


def test_seed_list_cycles_and_bad_actions_raise():
    env = RoutingView(level=0, seeds=[7, 8])
    _, info = env.reset()
    assert info["level_seed"] == 7
    assert env.reset()[1]["level_seed"] == 8
    assert env.reset()[1]["level_seed"] == 7
    mask = env.action_masks()
    with pytest.raises(InvalidActionError, match="train"):
        env.step(5)
    if not mask.all():
        with pytest.raises(InvalidActionError, match="mask"):
            env.step(int(np.flatnonzero(~mask)[0]))
    _play(env)
    with pytest.raises(EpisodeFinishedError):
        env.step(0)


def test_masked_action_default_replaces_instead_of_raising():
    env = RoutingView(level=1, seeds=[0], masked_action="default")
    env.reset()
    for _ in range(300):
        mask = env.action_masks()
        bad = np.flatnonzero(~mask)
        _, _, term, _, _ = env.step(int(bad[0]) if bad.size else 0)
        if term:
            break
    assert term


def test_bad_constructor_arguments():
    with pytest.raises(UnknownNameError, match="level"):
        RoutingView(level=9)
    with pytest.raises(UnknownNameError, match="partner 'nope'"):
        RoutingView(partner="nope")
    with pytest.raises(ValueError, match="masked_action"):
        RoutingView(masked_action="ignore")
    with pytest.raises(ValueError, match="takes no partner"):
        MonolithicView(partner="greedy")
    with pytest.raises(ValueError, match="unknown reward weight"):
        RoutingView(reward={"speed": 1})
    with pytest.raises(PartnerModelError, match="does not exist"):
        DispatchView(partner="missing_model.zip")


@pytest.mark.parametrize("view, extractor, kwargs", [
    (DispatchView, "mads", {"embed_dim": 8, "net_arch": (16,)}),
    (RoutingView, "mapf", {"embed_dim": 16, "n_heads": 2, "net_arch": (16,)}),
    (MonolithicView, None, {}),
])
def test_short_maskable_ppo_learn_save_reload_predict(view, extractor, kwargs, tmp_path):
    from sb3_contrib import MaskablePPO

    from sb3_flatland.training.sb3 import extractor_class

    env = view(level=0)
    policy_kwargs = {"net_arch": [16]}
    if extractor:
        policy_kwargs.update(features_extractor_class=extractor_class(extractor), features_extractor_kwargs=kwargs)
    policy = "MultiInputPolicy" if view is DispatchView else "MlpPolicy"
    # Two updates of 128 decisions: learning, saving and reloading exercised (each level-0
    # reset builds a new Flatland instance, ~0.3 s, so longer runs cost tens of seconds per view).
    model = MaskablePPO(policy, env, n_steps=128, batch_size=64, n_epochs=1, seed=0, policy_kwargs=policy_kwargs)
    model.learn(256)
    assert model.num_timesteps >= 256
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = MaskablePPO.load(path)
    obs, _ = env.reset(seed=1)
    for _ in range(20):
        mask = env.action_masks()
        a1, _ = model.predict(obs, deterministic=True, action_masks=mask)
        a2, _ = loaded.predict(obs, deterministic=True, action_masks=mask)
        assert int(a1) == int(a2) and mask[int(a1)]
        obs, _, term, _, _ = env.step(int(a1))
        if term:
            obs, _ = env.reset()
    # The saved model plugs into the evaluator as a controller of its layer.
    controller = PolicyController.load(path)
    assert controller.view == {DispatchView: "dispatch", RoutingView: "routing", MonolithicView: "monolithic"}[view]
    if view is RoutingView:
        spec = f"greedy+{path}"
    elif view is DispatchView:
        spec = f"{path}+greedy"
        with pytest.raises(PartnerModelError, match="dispatch view, not of the routing"):
            DispatchView(partner=str(path))  # a dispatch view needs a routing partner
    else:
        spec = str(path)
    rec = evaluate_episode(spec, 0, 0)
    assert rec.metrics.n_trains == 7


def test_policy_controller_batches_one_forward_pass_per_timestep(tmp_path):
    from sb3_contrib import MaskablePPO

    env = RoutingView(level=0)
    model = MaskablePPO("MlpPolicy", env, n_steps=64, batch_size=32, seed=0, policy_kwargs={"net_arch": [8]})
    router = PolicyController(model)
    calls = []
    original = router.logits

    def counting_logits(obs):
        calls.append(np.asarray(obs).shape[0])
        return original(obs)

    router.logits = counting_logits
    from sb3_flatland.controllers import HierarchicalController
    from sb3_flatland.evaluation import make_simulator

    hc = HierarchicalController(GreedyDispatcher(), router)
    sim = make_simulator(hc, 1, 0)
    n_routing_steps = 0
    hc.reset(sim)
    while not sim.done:
        pending = sim.pending
        routing = [d for d in pending if d.kind == DecisionKind.ROUTING and d.mask.sum() > 1]
        n_routing_steps += bool(routing)  # a decision without a choice needs no forward pass
        if routing:  # the one batched pass answers as SB3's own deterministic predict would
            obs = router._builder.batch(routing)
            masks = np.stack([d.mask for d in routing])
            expected, _ = model.predict(obs, deterministic=True, action_masks=masks)
            np.testing.assert_array_equal(router.predict(obs, masks), expected)
            calls.pop()
        sim.step(hc.act(sim, pending))
    assert len(calls) == n_routing_steps and max(calls) >= 1


def test_finished_episodes_are_freed():
    """Flatland's method caches would keep every env alive (~10 MB each); make_env releases them."""
    import gc
    import weakref

    env = RoutingView(level=0)
    env.reset(seed=0)
    first = weakref.ref(env.sim.env)
    for s in range(1, 4):
        env.reset(seed=s)
    gc.collect()
    assert first() is None


def test_model_of_no_view_is_refused_with_its_space(tmp_path):
    # E.g. a monolithic model saved before the branch actions were added (Box (60,)).
    from stable_baselines3 import PPO

    env = gym.make("CartPole-v1")
    path = tmp_path / "other.zip"
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, seed=0, device="cpu").save(path)
    with pytest.raises(PartnerModelError, match=r"no view of this version .*must be retrained"):
        PolicyController.load(path, view="monolithic")
    with pytest.raises(PartnerModelError, match="no view of this version"):
        PolicyController.load(path)
