"""Per-train credit in the single-train views and MaskablePPO's per-train rollout buffer: exact rewards on
hand-made rails, the chain arithmetic on hand-made streams, short ``learn()`` runs and every error path."""

from __future__ import annotations

import numpy as np
import pytest
import rails
import torch
from rails import E, W, Train, build_env

from sb3_flatland.envs import base
from sb3_flatland.envs.dispatch import DispatchView
from sb3_flatland.envs.routing import RoutingView
from sb3_flatland.envs.timestep import TimestepView
from sb3_flatland.training.sb3 import ConfigError, algo_class, reward_credit
from sb3_flatland.training.train_credit import (
    TrainCreditError, TrainCreditPPO, TrainDictRolloutBuffer, TrainRolloutBuffer, train_chain_advantages,
)

# Row 0: trains 0 (east) and 1 (west) on one line, head-on; row 1: train 2 alone, latest arrival 7.
MIXED = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1)), Train((1, 1), E, (1, 8), latest_arrival=7)]


def _dispatch_episode(env: DispatchView, answer) -> tuple[list, list, list, float]:
    """One episode of ``env`` answered by ``answer(handle, timestep) -> action``, fed into a per-train buffer with all
    values 0 (so each advantage is the train's discounted own return). Returns (decided trains, buffer rewards,
    advantages, the episode's global return)."""
    obs, info = env.reset(seed=0)
    steps = []
    done, total = False, 0.0
    while not done:
        a = answer(info["handle"], info["timestep"])
        new_obs, r, done, _, info = env.step(a)
        steps.append((obs, a, r, info))
        total += r
        obs = new_obs
    buf = TrainDictRolloutBuffer(len(steps), env.observation_space, env.action_space, gamma=1.0, gae_lambda=1.0, n_envs=1)
    for k, (o, a, r, inf) in enumerate(steps):
        buf.record([inf])
        buf.add({key: v[None] for key, v in o.items()}, np.array([[a]]), np.array([r]), np.array([k == 0]),
                torch.zeros(1), torch.zeros(1), action_masks=np.ones((1, 2), dtype=bool))
    buf.compute_returns_and_advantage(last_values=torch.zeros(1), dones=np.array([True]))
    return list(buf.trains[:, 0]), list(buf.rewards[:, 0]), list(buf.advantages[:, 0]), total


def test_each_train_is_paid_its_own_arrival_and_deadlock_at_its_own_decision(monkeypatch):
    # Every train is dispatched at its first decision: trains 0 and 1 meet head-on and deadlock, train 2 arrives on
    # (1, 8) at step 9, two steps after its latest arrival. Own terms only (global_share 0): each train's one
    # decision is paid exactly its own outcome, whatever the others' decisions came to.
    monkeypatch.setattr(base, "make_env", lambda level, seed: build_env(rails.two_tracks(), MIXED, 60))
    env = DispatchView(0, reward={"credit": "train", "global_share": 0, "delay": 0.5})
    trains, rewards, adv, total = _dispatch_episode(env, lambda h, t: 0)
    assert [a.arrival_time for a in env.sim.env.agents] == [None, None, 9]
    assert trains == [0, 1, 2]
    assert rewards == [-1.0, -1.0, pytest.approx(1 - 0.5 * 2 / 60)]
    assert adv == rewards  # values 0, one decision per train
    # The view's own step rewards stay the global reward: the same return as with global credit.
    glob = DispatchView(0, reward={"delay": 0.5})
    glob.reset(seed=0)
    done, glob_total = False, 0.0
    while not done:
        _, r, done, _, _ = glob.step(0)
        glob_total += r
    assert total == pytest.approx(glob_total) and total != 0


def test_a_train_that_waits_is_paid_nothing_until_the_decision_that_sends_it(monkeypatch):
    # Train 1 waits until train 0 has arrived (step 8 on (0, 8), which it then leaves free), then goes: every train
    # arrives. Train 1's waits are paid 0; its dispatch is paid its arrival; with gamma 0.5 (per decision of the
    # train, not per step of the stream) the advantage of its k-th last decision is 0.5^k.
    monkeypatch.setattr(base, "make_env", lambda level, seed: build_env(rails.two_tracks(), MIXED, 60))
    env = DispatchView(0, reward={"credit": "train", "global_share": 0})
    trains, rewards, _, _ = _dispatch_episode(env, lambda h, t: 1 if h == 1 and t < 10 else 0)
    assert [a.arrival_time is not None for a in env.sim.env.agents] == [True, True, True]
    ones = [k for k, h in enumerate(trains) if h == 1]
    assert len(ones) > 3 and trains.count(0) == trains.count(2) == 1
    assert [rewards[k] for k in ones] == [0.0] * (len(ones) - 1) + [1.0]
    assert rewards[trains.index(0)] == rewards[trains.index(2)] == 1.0
    # The same chain discounted per decision of train 1.
    r = np.array([rewards[k] for k in ones])
    _, adv = train_chain_advantages(np.zeros(len(r), dtype=int), [np.array([x]) for x in r], np.zeros(len(r)),
                                    np.eye(1, len(r), 0)[0], 0.0, True, -1, 0.5, 1.0)
    assert list(adv) == [0.5 ** k for k in range(len(r) - 1, -1, -1)]


def test_summed_over_decisions_the_own_terms_are_n_times_the_global_terms():
    # Level 1, seed 2, every train dispatched as soon as asked (the greedy rule): arrivals and deadlocks both happen.
    # Flatland's own term is global only (weight 0 here), and with global_share 0 each train's terms reach its own
    # decisions only: their sum over the episode is n times the global return. With a share s, every train also
    # gets s times each step's global reward from its first decision on (here: every train is asked at step 0's
    # timestep or later, so the shares add up to at most n * s * the global return).
    config = {"flatland": 0, "delay": 0.3, "cancellation": 0.2}
    own_env = DispatchView(1, seeds=[2], reward={**config, "credit": "train", "global_share": 0})
    _, rewards, _, total = _dispatch_episode(own_env, lambda h, t: 0)
    m = own_env.sim.metrics()
    assert m.n_deadlocked > 0 and m.n_arrived > 0
    assert total != 0
    assert sum(rewards) == pytest.approx(own_env.sim.n_trains * total, abs=1e-5)


def test_the_share_adds_the_global_reward_accrued_over_each_trains_span(monkeypatch):
    # MIXED, all dispatched at once: each train's only decision is paid its own outcome plus s times the whole
    # episode's global reward (its span runs from its decision to the end).
    monkeypatch.setattr(base, "make_env", lambda level, seed: build_env(rails.two_tracks(), MIXED, 60))
    env = DispatchView(0, reward={"credit": "train", "global_share": 0.25, "delay": 0.5})
    trains, rewards, _, total = _dispatch_episode(env, lambda h, t: 0)
    own = [-1.0, -1.0, 1 - 0.5 * 2 / 60]
    # Train 0's decision is the first step: it is paid every step's share; trains 1 and 2 lose the share of the
    # (zero) reward accrued before their decisions.
    assert rewards == [pytest.approx(o + 0.25 * total, abs=1e-6) for o in own]


# --------------------------------------------------------------------------------------------- the chains
def test_chains_interleave_and_bootstrap_where_the_rollout_cuts_them():
    # Stream of one env: trains 0, 1, 0, 1, 0; values 1..5; no episode end; the stream's next decision is train 1's
    # (value 10). Train 0's rewards (its column) and train 1's interleave.
    trains = np.array([0, 1, 0, 1, 0])
    R = [np.array([1.0, 0.0]), np.array([0.0, 2.0]), np.array([3.0, 1.0]), np.array([0.0, 0.0]), np.array([4.0, 5.0])]
    values = np.arange(1.0, 6.0)
    rew, adv = train_chain_advantages(trains, R, values, np.zeros(5), 10.0, False, 1, gamma=0.5, gae_lambda=1.0)
    # Train 0: decisions at 0, 2, 4; rewards 1+0 (steps 0-1), 3+0 (steps 2-3), 4 (step 4).
    # Train 1: decisions at 1, 3; rewards 2+1 (steps 1-2), 0+5 (steps 3-4, then cut: the next decision is train 1's).
    assert list(rew) == [1.0, 3.0, 3.0, 5.0, 4.0]
    # Train 0's last decision bootstraps with its own value (5): delta = 4 + 0.5*5 - 5 = 1.5.
    d4 = 4 + 0.5 * 5 - 5
    d2 = 3 + 0.5 * 5 - 3
    d0 = 1 + 0.5 * 3 - 1
    d3 = 5 + 0.5 * 10 - 4
    d1 = 3 + 0.5 * 4 - 2
    expected = [d0 + 0.5 * (d2 + 0.5 * d4), d1 + 0.5 * d3, d2 + 0.5 * d4, d3, d4]
    assert adv == pytest.approx(expected)


def test_chains_end_with_the_episode():
    # Train 0 decides at steps 0 and 2 of one episode; step 2 ends it; step 3 starts a new episode of 3 trains.
    trains = np.array([0, 1, 0, 2])
    R = [np.array([1.0, 0.0]), np.array([0.0, 0.0]), np.array([2.0, 7.0]), np.array([0.0, 0.0, 3.0])]
    rew, adv = train_chain_advantages(trains, R, np.zeros(4), np.array([1, 0, 0, 1]), 100.0, True, -1, 1.0, 1.0)
    # Train 1 is paid 7 (accrued at step 2, before the end); nothing of the new episode reaches the old one.
    assert list(rew) == [1.0, 7.0, 2.0, 3.0]
    assert list(adv) == [3.0, 7.0, 2.0, 3.0]


# ------------------------------------------------------------------------------------------------- learning
@pytest.mark.parametrize("view", [RoutingView, DispatchView])
def test_train_credit_ppo_learns_with_one_chain_per_train(view):
    env = view(0, reward={"credit": "train"}, shield=True)
    model = TrainCreditPPO("MultiInputPolicy" if view is DispatchView else "MlpPolicy", env, n_steps=64, batch_size=64,
                           n_epochs=1, seed=0, verbose=0)
    model.learn(128)
    buf = model.rollout_buffer
    assert isinstance(buf, (TrainRolloutBuffer, TrainDictRolloutBuffer))
    assert len(set(buf.trains[:, 0])) > 1 and (buf.trains >= 0).all()
    np.testing.assert_allclose(buf.returns, buf.advantages + buf.values, rtol=1e-6)


def test_algo_class_picks_the_per_train_buffer_from_the_reward():
    from sb3_contrib import MaskablePPO

    assert algo_class("maskable_ppo") is MaskablePPO
    assert algo_class("maskable_ppo", reward_credit({"reward": {"credit": "train"}})) is TrainCreditPPO
    assert reward_credit({}) == "global"
    with pytest.raises(ConfigError, match="maskable_ppo"):
        algo_class("ppo", "train")
    with pytest.raises(ConfigError, match="credit"):
        reward_credit({"reward": {"credit": "mine"}})
    # The shipped monolithic section trains on per-train credit (it collapsed on the global reward); the others'
    # sections keep the global reward, which make run's --credit train overrides.
    from pathlib import Path

    from sb3_flatland.training.sb3 import load_hyperparams

    conf = Path(__file__).resolve().parent.parent / "zoo_configs" / "maskable_ppo.yml"
    credits = {view: reward_credit(load_hyperparams(conf, view, "maskable_ppo").env_kwargs)
               for view in ("routing", "dispatch", "monolithic")}
    assert credits == {"routing": "global", "dispatch": "global", "monolithic": "train"}


def test_per_train_credit_refusals():
    from sb3_contrib import MaskablePPO

    # One step of the timestep view answers several trains with one value: no train's decision to pay.
    with pytest.raises(ValueError, match="one train's decision per step"):
        TimestepView(0, reward={"credit": "train"})
    # A global-credit env has no per-train records.
    with pytest.raises(TrainCreditError, match="credit"):
        TrainCreditPPO("MlpPolicy", RoutingView(0), n_steps=64, batch_size=64, n_epochs=1, seed=0).learn(64)
    # Plain MaskablePPO with the per-train buffer records nothing: refused when the advantages are computed.
    model = MaskablePPO("MlpPolicy", RoutingView(0, reward={"credit": "train"}), n_steps=64, batch_size=64, n_epochs=1,
                        seed=0, rollout_buffer_class=TrainRolloutBuffer)
    with pytest.raises(TrainCreditError, match="TrainCreditPPO"):
        model.learn(64)
    # A buffer class without chains is refused by TrainCreditPPO.
    from sb3_contrib.common.maskable.buffers import MaskableRolloutBuffer

    with pytest.raises(TrainCreditError, match="per-train chains"):
        TrainCreditPPO("MlpPolicy", RoutingView(0, reward={"credit": "train"}), rollout_buffer_class=MaskableRolloutBuffer)


def test_train_sb3_builds_the_per_train_model_from_credit_and_validates_at_eval_freq(tmp_path):
    from sb3_flatland.commands.train_sb3 import build_parser
    from sb3_flatland.training.experiment import SB3Run

    run = SB3Run(view="dispatch", level=0, credit="train", shield=True, log_root=str(tmp_path), no_progress=True,
                 eval_freq=5000, n_envs=2)
    run.setup()
    run.build()
    assert isinstance(run.model, TrainCreditPPO) and run.env_kwargs["reward"] == {"arrival": 2.0, "credit": "train"}
    # --eval-freq overrides the config's validation period (in decisions over all envs).
    run.run_dir, run.start_policy = tmp_path, None
    assert run.callbacks()[1].eval_freq == 2500
    run.venv.close()
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["--credit", "mine"])
    assert exc.value.code == 2


def test_a_resumed_run_keeps_its_credit_and_validation_period(tmp_path):
    import yaml

    from sb3_flatland.training.experiment import SB3Run

    # An expert warm start that stopped before its first checkpoint resumes from its config.yml alone.
    (tmp_path / "config.yml").write_text(yaml.safe_dump({"args": {"credit": "train", "eval_freq": 5000, "init": "pp_decisions"}}))
    run = SB3Run()
    run.resume_from(str(tmp_path))
    assert (run.credit, run.eval_freq) == ("train", 5000)
    again = SB3Run(eval_freq=7000)
    again.resume_from(str(tmp_path), given={"eval_freq"})
    assert (again.credit, again.eval_freq) == ("train", 7000)
