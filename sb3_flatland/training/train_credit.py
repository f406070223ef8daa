"""Per-train credit for MaskablePPO: one trajectory per train inside the single-train views' interleaved stream.

A single-train view (routing, dispatch, monolithic) asks the trains in turn, so consecutive decisions of its stream
belong to different trains. With ``reward={"credit": "train"}`` the view reports, at every step, which train it asked
(``info["decided"]``) and what accrued to each train during the step (``info["train_rewards"]``, float64
``[n_trains]``: the train's own terms plus ``global_share`` of the global reward; see
:class:`~sb3_flatland.envs.base.DecisionView`). :class:`TrainCreditPPO` keeps those, and its rollout buffer computes
the advantages along each train's own chain of decisions:

- the reward of train ``i``'s decision at step ``t`` is everything that accrued to train ``i`` from step ``t`` until
  its next decision (or the end of the episode: then there is no next value);
- ``δ = r + γ·V(s_next of train i) − V(s_t)``, and GAE(λ) runs along the chain, so ``γ`` discounts per decision of
  the train, not per step of the stream.

A chain that the end of the rollout cuts before the train's next decision bootstraps with ``last_values`` when the
stream's next decision is the same train's, else with the train's own last value estimate (its next state is not
in the buffer). The buffer's ``rewards`` hold the per-decision rewards so computed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.buffers import MaskableDictRolloutBuffer, MaskableRolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback

from sb3_flatland.errors import Sb3FlatlandError


class TrainCreditError(Sb3FlatlandError, RuntimeError):
    """A rollout without the per-train records (an env without ``reward={"credit": "train"}``)."""


def train_chain_advantages(
    trains: np.ndarray,
    train_rewards: list,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_value: float,
    done: bool,
    next_train: int,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-decision rewards and GAE advantages of one env's stream, along each train's own decisions.

    :param trains: int ``[T]``: the train whose decision each step answered.
    :param train_rewards: ``T`` float arrays ``[n_trains]``: what accrued to each train during each step.
    :param values: float ``[T]``: the value estimates of the steps' observations.
    :param episode_starts: ``[T]``: 1 where a step's observation starts an episode.
    :param last_value: the value of the observation after the last step.
    :param done: whether the last step ended its episode.
    :param next_train: the train of the observation after the last step.
    :return: (float32 ``[T]`` rewards, float32 ``[T]`` advantages).
    """
    T = len(trains)
    rewards = np.zeros(T, dtype=np.float64)
    adv = np.zeros(T, dtype=np.float64)
    n = len(train_rewards[T - 1])
    acc = np.zeros(n)
    # nan: bootstrap with the chain's own last value (its next state lies beyond the buffer).
    next_value = np.full(n, np.nan)
    if not done and 0 <= next_train < n:
        next_value[next_train] = last_value
    next_adv = np.zeros(n)
    for t in reversed(range(T)):
        ends = done if t == T - 1 else bool(episode_starts[t + 1])
        if ends:
            n = len(train_rewards[t])
            acc, next_value, next_adv = np.zeros(n), np.zeros(n), np.zeros(n)
        acc += train_rewards[t]
        i = int(trains[t])
        v_next = values[t] if np.isnan(next_value[i]) else next_value[i]
        rewards[t] = acc[i]
        adv[t] = acc[i] + gamma * v_next - values[t] + gamma * gae_lambda * next_adv[i]
        acc[i], next_value[i], next_adv[i] = 0.0, values[t], adv[t]
    return rewards.astype(np.float32), adv.astype(np.float32)


class _TrainChains:
    """The per-train records of a rollout buffer and the advantages computed from them (a mixin of SB3's buffers)."""

    def reset(self) -> None:
        super().reset()
        self.trains = np.full((self.buffer_size, self.n_envs), -1, dtype=np.int64)
        self.train_rewards: list[list[Any]] = [[None] * self.n_envs for _ in range(self.buffer_size)]
        self.next_trains = np.full(self.n_envs, -1, dtype=np.int64)

    def record(self, infos: list[dict]) -> None:
        """Keep the per-train entries of the step about to be added (``infos`` of every env)."""
        for e, info in enumerate(infos):
            if "decided" not in info:
                raise TrainCreditError("per-train credit needs the env's info['decided'] and info['train_rewards']: "
                                       "make the view with reward={'credit': 'train'}")
            self.trains[self.pos, e] = info["decided"]
            self.train_rewards[self.pos][e] = np.asarray(info["train_rewards"], dtype=np.float64)
            self.next_trains[e] = info.get("handle", -1)

    def compute_returns_and_advantage(self, last_values, dones: np.ndarray) -> None:
        if (self.trains < 0).any():
            raise TrainCreditError("a rollout step has no per-train record: train with TrainCreditPPO on a view made "
                                   "with reward={'credit': 'train'}")
        last = last_values.clone().cpu().numpy().flatten()
        for e in range(self.n_envs):
            r, a = train_chain_advantages(
                self.trains[:, e], [self.train_rewards[t][e] for t in range(self.buffer_size)], self.values[:, e],
                self.episode_starts[:, e], float(last[e]), bool(dones[e]), int(self.next_trains[e]), self.gamma,
                self.gae_lambda)
            self.rewards[:, e], self.advantages[:, e] = r, a
        self.returns = self.advantages + self.values


class TrainRolloutBuffer(_TrainChains, MaskableRolloutBuffer):
    """MaskablePPO's rollout buffer with advantages along each train's own decisions (module docstring)."""


class TrainDictRolloutBuffer(_TrainChains, MaskableDictRolloutBuffer):
    """The same for Dict observations (the dispatch view's MADS)."""


class _RecordTrains(BaseCallback):
    """Hands each step's infos to the rollout buffer before the step is added to it."""

    def _on_step(self) -> bool:
        self.model.rollout_buffer.record(self.locals["infos"])
        return True


class TrainCreditPPO(MaskablePPO):
    """MaskablePPO with per-train credit: same arguments, same policies; the env must be a single-train view made with
    ``reward={"credit": "train"}`` (module docstring). Not for ``VecNormalize`` reward scaling: the per-train rewards
    come from the infos, unscaled."""

    def _setup_model(self) -> None:
        if self.rollout_buffer_class is None:
            dict_obs = isinstance(self.observation_space, spaces.Dict)
            self.rollout_buffer_class = TrainDictRolloutBuffer if dict_obs else TrainRolloutBuffer
        super()._setup_model()
        if not isinstance(self.rollout_buffer, _TrainChains):
            raise TrainCreditError(f"rollout_buffer_class {self.rollout_buffer_class.__name__} keeps no per-train "
                                   "chains; leave it unset")

    def _init_callback(self, callback, progress_bar: bool = False) -> BaseCallback:
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        return super()._init_callback(CallbackList([_RecordTrains(), callback]), progress_bar)


__all__ = ["TrainCreditError", "TrainCreditPPO", "TrainDictRolloutBuffer", "TrainRolloutBuffer", "train_chain_advantages"]
