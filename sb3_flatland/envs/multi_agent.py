"""The decision-level simulator as a PettingZoo ``ParallelEnv``: every train an agent, both layers at once.

One ``step`` is one timestep at which some train has a decision (the simulator skips the others, as the views do).
The agents are the trains still in the episode; those with a pending decision at this step are told so by their
observation's ``layer`` (1 dispatch, 2 routing) and ``action_mask``; the others (``layer`` 0: a train on its way
between decision cells, or not yet ready) may only answer 0, which is ignored. PettingZoo's parallel API requires
it: an agent that leaves ``agents`` is done and never returns, so a train cannot leave between its decisions.

Actions (one ``Discrete(3)`` for every agent, read by layer): dispatch 0 Dispatch / 1 Wait; routing 0 Planned /
1 Deviate / 2 Stop. A train is *terminated* when it arrives or is deadlocked (it never moves again); the trains left
when the episode ends are *truncated*. Rewards: the global reward (:mod:`sb3_flatland.sim.rewards`) accrued since the
previous step, the same for every agent present; with per-train credit (``reward={"credit": "train"}``) each train
its own terms accrued in the step (its arrival, its deadlock...) plus ``global_share`` of the global reward, so that
a train's arrival or deadlock is paid to that train at the step it happens, the step it is terminated at.
"""

from __future__ import annotations

import functools
from typing import Optional

import gymnasium as gym
import numpy as np
from flatland.envs.step_utils.states import TrainState
from pettingzoo import ParallelEnv

from sb3_flatland.controllers.plan_beside import PlanBeside
from sb3_flatland.envs.base import TRAIN_SEED_RANGE, allowed_action, check_masked_action
from sb3_flatland.sim.rewards import GlobalReward, RewardConfig, TrainReward
from sb3_flatland.errors import EpisodeFinishedError, InvalidActionError, UnknownNameError
from sb3_flatland.levels import LevelLike, check_seed, get_level, make_env
from sb3_flatland.observations.builders import DispatchObservation, RoutingObservation
from sb3_flatland.observations.mads import mads_space
from sb3_flatland.observations.mapf import MAPF_LAYOUTS, mapf_space
from sb3_flatland.sim.decision_sets import DEFAULT_DECISION_SET
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.sim.options import SimOptions

#: ``layer`` of an agent's observation: no decision now, a dispatch decision, a routing decision.
IDLE, DISPATCH, ROUTING = 0, 1, 2
N_ACTIONS = 3
_DONE = int(TrainState.DONE)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class TrainsParallelEnv(ParallelEnv):
    """PettingZoo parallel env over one level's trains (agents ``train_0`` ... ``train_{n-1}``).

    :param level: level id or :class:`~sb3_flatland.levels.Level`.
    :param decision_set: where on-map trains are asked (see :class:`~sb3_flatland.envs.base.DecisionView`).
    :param shield: run under the shield (:mod:`sb3_flatland.sim.shield`): masked moves are out of ``action_mask``.
    :param reward: :class:`RewardConfig` or a dict of its weights.
    :param n_slots: active-train slots of the MADS observation; ``k``: its candidate paths per train.
    :param mapf_layout: the MAPF observation layout (``"paper"``, ``"look_through"`` or ``"plan"``: the
        rescheduler runs beside the routing agents and its plan is the fourth row,
        :class:`~sb3_flatland.controllers.plan_beside.PlanBeside`).
    :param masked_action: ``"raise"`` (default) raises :class:`InvalidActionError` on a masked action; ``"default"``
        replaces it by the first allowed one (for samplers that ignore masks, as PettingZoo's seed test does).
    :param render_mode: ``"rgb_array"`` (Flatland's renderer) or None.

    ``reset(seed=s)`` plays level seed ``s``; ``reset()`` draws the next level seed from a stream seeded by the last
    ``seed`` given (outside the test seeds 0-49). Observations: ``{"layer": int, "dispatch": MADS Dict, "routing":
    float32 [3, 53] ([4, 53] in the plan layout), "action_mask": int8 [3]}``, the layer's observation filled and the
    other zero.
    """

    metadata = {"render_modes": ["rgb_array"], "name": "sb3_flatland_trains_v0"}

    def __init__(self, level: LevelLike = 0, decision_set: str = DEFAULT_DECISION_SET, shield: bool = False,
                 reward: RewardConfig | dict | None = None, n_slots: int = 80, k: int = 2, mapf_layout: str = "paper",
                 masked_action: str = "raise", render_mode: Optional[str] = None) -> None:
        self.level = get_level(level)
        #: The simulator's options, built and checked once, passed whole to every episode's simulator.
        self.options = SimOptions(decision_set, shield)
        self.reward_config = RewardConfig.from_dict(reward)
        if mapf_layout not in MAPF_LAYOUTS:
            raise UnknownNameError(f"unknown mapf_layout {mapf_layout!r}; known: {', '.join(MAPF_LAYOUTS)}")
        self.masked_action = check_masked_action(masked_action)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: only 'rgb_array' or None")
        self.n_slots, self.k, self.mapf_layout, self.render_mode = int(n_slots), int(k), mapf_layout, render_mode
        self.possible_agents = [f"train_{h}" for h in range(self.level.n_trains)]
        self._handle = {a: h for h, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._space = gym.spaces.Dict({
            "layer": gym.spaces.Discrete(3),
            "dispatch": mads_space(self.n_slots, self.k),
            "routing": mapf_space(mapf_layout),
            "action_mask": gym.spaces.MultiBinary(N_ACTIONS),
        })
        self._action_space = gym.spaces.Discrete(N_ACTIONS)
        # The observation of the layer a train is not deciding in: zeros, made once and shared (read-only).
        self._zero = {"dispatch": {k: _read_only(np.zeros(sp.shape, sp.dtype)) for k, sp in self._space["dispatch"].spaces.items()},
                      "routing": _read_only(np.zeros(self._space["routing"].shape, self._space["routing"].dtype))}
        self._rng = np.random.default_rng()
        self.sim: Optional[Simulator] = None
        self.level_seed: Optional[int] = None
        self._renderer = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> gym.spaces.Dict:
        return self._space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> gym.spaces.Discrete:
        return self._action_space

    # ------------------------------------------------------------------------------------------ episode
    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        """Start the episode of level seed ``seed`` (or the next drawn one); ``options`` are not used."""
        if seed is not None:
            self._rng = np.random.default_rng(check_seed(seed))
            self.level_seed = int(seed)
        else:
            self.level_seed = int(self._rng.integers(*TRAIN_SEED_RANGE))
        self.sim = Simulator(make_env(self.level, self.level_seed), options=self.options)
        if self.sim.n_trains != len(self.possible_agents):  # a map of its own (the tests' hand-made rails)
            self.possible_agents = [f"train_{h}" for h in range(self.sim.n_trains)]
            self._handle = {a: h for h, a in enumerate(self.possible_agents)}
        self._dispatch_obs = DispatchObservation(self.sim, n_slots=self.n_slots, k=self.k)
        # The plan layout reads the rescheduler, run beside the routing agents (a fresh one each episode).
        self._routing_obs = RoutingObservation(self.sim, layout=self.mapf_layout, plan=PlanBeside.for_layout(self.mapf_layout))
        self._reward = GlobalReward(self.sim, self.reward_config)
        self._train_reward = TrainReward(self.sim, self.reward_config) if self.reward_config.credit == "train" else None
        self._renderer = None
        self.agents = list(self.possible_agents)
        self._advance()
        return self._observations(), self._infos()

    def step(self, actions: dict[str, int]):
        """Answer the pending decisions; the actions of agents without one are ignored (they may be absent).

        :raises InvalidActionError: for a pending decision without an action, or with a masked or non-integer one
            (with ``masked_action="raise"``).
        """
        if self.sim is None or not self.agents:
            raise EpisodeFinishedError("the episode is over; call reset()")
        answers = {}
        for d in self.sim.pending:
            agent = self.possible_agents[d.handle]
            if agent not in actions:
                raise InvalidActionError(f"{agent} has a pending {d.kind.name.lower()} decision and no action")
            answers[d.handle] = allowed_action(actions[agent], d.mask, self.masked_action, agent)
        self.sim.step(answers)
        self._advance()
        reward = self._reward.collect()
        present = list(self.agents)
        terminated = {a: False for a in present}
        truncated = {a: False for a in present}
        for agent in present:
            h = self._handle[agent]
            if self.sim.env.agents[h].state == _DONE or self.sim.deadlock_step[h] >= 0:
                terminated[agent] = True
            elif self.sim.done:
                truncated[agent] = True
        obs, infos = self._observations(present), self._infos(present)
        if self._train_reward is None:
            rewards = {a: reward for a in present}
        else:
            own, share = self._train_reward.collect(), self.reward_config.global_share
            rewards = {a: float(own[self._handle[a]] + share * reward) for a in present}
        self.agents = [a for a in present if not (terminated[a] or truncated[a])]
        if not self.agents:
            for a in present:
                infos[a]["metrics"] = self.sim.metrics().as_dict()
        return obs, rewards, terminated, truncated, infos

    def render(self):
        if self.render_mode is None:
            return None
        from sb3_flatland.rendering import frame, renderer

        if self._renderer is None:
            self._renderer = renderer(self.sim)
        return frame(self._renderer)

    def close(self) -> None:
        self._renderer = None

    # ------------------------------------------------------------------------------------------ helpers
    def _advance(self) -> None:
        """Step the simulator until some train has a decision or the episode ends (as the evaluator does)."""
        while not self.sim.done and not self.sim.pending:
            self.sim.step({})

    def _observations(self, agents: Optional[list[str]] = None) -> dict[str, dict]:
        agents = self.agents if agents is None else agents
        pending = {d.handle: d for d in self.sim.pending} if not self.sim.done else {}
        dispatch = [d for d in pending.values() if d.kind == DecisionKind.DISPATCH]
        routing = [d for d in pending.values() if d.kind == DecisionKind.ROUTING]
        built = {d.handle: o for d, o in zip(dispatch, self._dispatch_obs.each(dispatch) if dispatch else [])}
        routed = {d.handle: o for d, o in zip(routing, self._routing_obs.each(routing) if routing else [])}
        out = {}
        for agent in agents:
            h = self._handle[agent]
            d = pending.get(h)
            mask = np.zeros(N_ACTIONS, dtype=np.int8)
            if d is None:
                mask[0] = 1
            else:
                mask[: d.mask.shape[0]] = d.mask
            out[agent] = {
                "layer": IDLE if d is None else (DISPATCH if d.kind == DecisionKind.DISPATCH else ROUTING),
                "dispatch": built.get(h, self._zero["dispatch"]),
                "routing": routed.get(h, self._zero["routing"]),
                "action_mask": mask,
            }
        return out

    def _infos(self, agents: Optional[list[str]] = None) -> dict[str, dict]:
        agents = self.agents if agents is None else agents
        return {a: {"timestep": self.sim.elapsed_steps, "level_seed": self.level_seed} for a in agents}
