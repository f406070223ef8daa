"""The shared machinery of the Gymnasium views: one env step is one decision of one train.

Trains pending at the current timestep are visited in handle order; the simulator advances when all
of them have answered. Decisions of the other layer are answered by a *partner* controller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Optional, Sequence

import gymnasium as gym
import numpy as np

from sb3_flatland.errors import EpisodeFinishedError, InvalidActionError
from sb3_flatland.levels import LevelLike, check_seed, get_level, make_env
from sb3_flatland.registry import resolve_partner
from sb3_flatland.sim.decision_sets import DEFAULT_DECISION_SET
from sb3_flatland.sim.decisions import Decision, DecisionKind
from sb3_flatland.sim.rewards import GlobalReward, RewardConfig, TrainReward
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.views import ViewSpec
from sb3_flatland.sim.options import SimOptions

if TYPE_CHECKING:  # annotations only: the views reach controllers through the registry
    from sb3_flatland.controllers.base import Controller

#: Default range of level seeds for training streams; the evaluation seeds 0-49 lie outside it.
TRAIN_SEED_RANGE = (1000, 2**31 - 1)
#: What an env does with a masked action: raise :class:`InvalidActionError`, or take the first allowed action.
MASKED_ACTIONS = ("raise", "default")


def check_masked_action(value: str) -> str:
    """Return ``value`` if it is one of :data:`MASKED_ACTIONS`; :raises ValueError: otherwise."""
    if value not in MASKED_ACTIONS:
        raise ValueError(f"masked_action={value!r} must be 'raise' or 'default'")
    return value


def allowed_action(action: Any, mask: np.ndarray, masked_action: str, who: str) -> int:
    """``action`` as an int index of ``mask`` (bool ``[n_actions]``), or, with ``masked_action="default"``, the first
    allowed action in place of a masked or out-of-range one.

    :param who: how the message names the train (``"train 3"``).
    :raises InvalidActionError: for an action that is not an integer, or masked with ``masked_action="raise"``.
    """
    try:
        a = int(action)
    except (TypeError, ValueError):
        raise InvalidActionError(f"{who}: action {action!r} is not an integer") from None
    if not (0 <= a < mask.shape[0]) or not mask[a]:
        if masked_action == "raise":
            raise InvalidActionError(f"{who}: action {action!r} is not allowed; mask={mask.astype(int).tolist()}")
        a = int(np.flatnonzero(mask)[0])
    return a


class DecisionView(gym.Env):
    """A single-agent Gymnasium env over the decisions of one or both layers of a :class:`Simulator`.

    :param level: level id or :class:`~sb3_flatland.levels.Level`.
    :param seeds: level seeds to cycle through, one per episode (e.g. evaluation seeds); if None,
        each episode draws a seed from ``seed_range`` with the env's RNG (seeded by ``reset(seed=...)``).
        Either way ``reset(seed=...)`` restarts the stream (the cycle from ``seeds[0]``), so that the
        same seed gives the same episodes (as Gymnasium's ``check_env`` requires).
    :param seed_range: ``[low, high)`` of drawn level seeds.
    :param partner: controller of the other layer: a name (``"greedy"``, ``"conflict_aware"``...),
        a :class:`Controller`, or the path of a trained model of the other view.
    :param reward: :class:`RewardConfig` or a dict of its weights.
    :param masked_action: ``"raise"`` (default) raises :class:`InvalidActionError` on a masked action;
        ``"default"`` replaces it by the first allowed action, for algorithms without masks and for
        the env checkers of SB3 and Gymnasium (their random actions ignore masks).
    :param decision_set: where on-map trains are asked, a name of
        :data:`~sb3_flatland.sim.decision_sets.DECISION_SETS` (default ``"signals"``: decision points and
        holding decisions in the last two cells before every junction; ``"decision_points"`` is the paper's).
    :param shield: run the simulator under the shield (:mod:`sb3_flatland.sim.shield`): moves onto track an
        oncoming train is committed to are masked out of the decisions the view (and its partner) sees.

    **Per-train credit** (``reward={"credit": "train"}``): the step's reward stays the global one (so episode
    returns compare across credits), and every step's ``info`` adds ``decided`` (the handle of the train whose
    decision the step answered) and ``train_rewards`` (float64 ``[n_trains]``: each train's own terms accrued in
    the step plus ``global_share`` of the step's global reward). A rollout buffer that keeps one trajectory per
    train (:class:`~sb3_flatland.training.train_credit.TrainCreditPPO`) pays each train's decision what accrued to
    that train until its next decision.
    """

    metadata: dict[str, Any] = {"render_modes": []}
    #: Whether one step answers one train's decision, so that per-train credit can follow each train's decisions.
    per_train_steps: bool = True
    #: The view this env serves (:data:`~sb3_flatland.views.VIEWS`): its decisions, its partner's layer.
    view_spec: ViewSpec

    @property
    def kinds(self) -> frozenset:
        """The decision kinds the learner answers."""
        return self.view_spec.kinds

    @property
    def partner_kind(self) -> Optional[DecisionKind]:
        """The layer the partner answers (None: the view decides both)."""
        return self.view_spec.partner_kind

    def __init__(
        self,
        level: LevelLike = 0,
        seeds: Optional[Sequence[int]] = None,
        seed_range: tuple[int, int] = TRAIN_SEED_RANGE,
        partner: Any = None,
        reward: RewardConfig | dict | None = None,
        masked_action: str = "raise",
        decision_set: str = DEFAULT_DECISION_SET,
        shield: bool = False,
    ) -> None:
        super().__init__()
        #: The simulator's options, built and checked once, passed whole to every episode's simulator.
        self.options = SimOptions(decision_set, shield)
        self.level = get_level(level)
        self.seeds = [check_seed(s) for s in seeds] if seeds is not None else None
        if self.seeds is not None and not self.seeds:
            raise ValueError("seeds must not be empty")
        lo, hi = seed_range
        check_seed(lo)
        if not lo < hi:
            raise ValueError(f"seed_range {seed_range!r} must satisfy low < high")
        self.seed_range = (int(lo), int(hi))
        self.masked_action = check_masked_action(masked_action)
        self.reward_config = RewardConfig.from_dict(reward)
        self.per_train_credit = self.reward_config.credit == "train"
        if self.per_train_credit and not self.per_train_steps:
            # One step answers several trains with one value estimate: there is no decision of one train to pay.
            raise ValueError(f"{type(self).__name__}: credit='train' needs one train's decision per step; use "
                             "TrainsParallelEnv (envs/multi_agent.py), a single-train view, or credit='global'")
        self.partner: Optional[Controller] = None
        if self.partner_kind is not None:
            self.partner = resolve_partner(partner if partner is not None else self.view_spec.default_partner, self.partner_kind)
        elif partner is not None:
            raise ValueError(f"{type(self).__name__} decides for both layers and takes no partner")
        self._episode = 0
        self.sim: Optional[Simulator] = None
        self._queue: list[Decision] = []
        self._answers: dict[int, int] = {}
        self._obs_queue: Any = None
        self._carry = 0.0
        self._return = 0.0
        self._train_reward: Optional[TrainReward] = None
        self._train_carry: Optional[np.ndarray] = None
        self._steps_before = 0  # simulator steps of the episodes before the current one

    # --------------------------------------------------------- to implement
    def _start(self, sim: Simulator) -> None:
        """New episode: build per-map observation caches."""

    def _observe(self, sim: Simulator, decisions: list[Decision]) -> list:
        """Observations of ``decisions`` (all pending at the current timestep)."""
        raise NotImplementedError

    def _mask(self, sim: Simulator, decision: Decision) -> np.ndarray:
        return decision.mask

    def _to_sim_action(self, sim: Simulator, decision: Decision, action: int) -> int:
        return action

    # ------------------------------------------------------------- gym API
    def _next_level_seed(self) -> int:
        if self.seeds is not None:
            s = self.seeds[self._episode % len(self.seeds)]
        else:
            s = int(self.np_random.integers(*self.seed_range))
        self._episode += 1
        return s

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is not None:
            self._episode = 0
        if options and "level_seed" in options:
            level_seeds = [check_seed(options["level_seed"])]
        else:
            level_seeds = None
        for _ in range(50):
            self._steps_before = self.simulated_steps
            level_seed = level_seeds[0] if level_seeds else self._next_level_seed()
            sim = Simulator(make_env(self.level, level_seed), options=self.options)
            self.sim = sim
            self.level_seed = level_seed
            if self.partner is not None:
                self.partner.reset(sim)
            self._start(sim)
            self._reward = GlobalReward(sim, self.reward_config)
            if self.per_train_credit:
                self._train_reward = TrainReward(sim, self.reward_config)
                self._train_carry = np.zeros(sim.n_trains, dtype=np.float64)
            self._return = 0.0
            self._queue, self._answers = [], {}
            self._carry = self._advance()
            if self._queue:
                return self._current_obs(), self._info()
            if level_seeds:
                break
        raise RuntimeError(f"{type(self).__name__}: no decision of this layer in episodes of level {self.level.name} (seed {level_seed})")

    def step(self, action):
        if not self._queue:
            raise EpisodeFinishedError("the episode is over; call reset()")
        sim = self.sim
        decision = self._queue[0]
        a = allowed_action(action, self._mask(sim, decision), self.masked_action, f"train {decision.handle}")
        self._answers[decision.handle] = self._to_sim_action(sim, decision, a)
        self._queue.pop(0)
        self._obs_queue.pop(0)
        reward = self._carry
        self._carry = 0.0
        if not self._queue:
            reward += self._finish_timestep()
        return self._step_result(reward, decision.handle)

    def _finish_timestep(self) -> float:
        """Every pending decision is answered: step the simulator and advance to the next decision of this view."""
        self.sim.step(self._answers)
        self._answers = {}
        return self._advance()

    def _step_result(self, reward: float, decided: int = -1):
        """The ``(obs, reward, terminated, truncated, info)`` of a step that accrued ``reward`` and answered train
        ``decided``'s decision."""
        self._return += reward
        terminated = not self._queue
        obs = self._current_obs() if not terminated else self._terminal_obs()
        info = self._info()
        if self.per_train_credit:
            info["decided"] = int(decided)
            info["train_rewards"] = self._train_carry + self.reward_config.global_share * reward
            self._train_carry = np.zeros_like(self._train_carry)
        if terminated:
            info["metrics"] = self.sim.metrics().as_dict()
            info["episode_return"] = self._return
            # SB3's eval callbacks log this at the episode's end (``successes`` in evaluations.npz).
            info["is_success"] = info["metrics"]["success_rate"]
        return obs, float(reward), terminated, False, info

    def action_masks(self) -> np.ndarray:
        """bool mask of the current decision's actions (read by sb3-contrib's MaskablePPO)."""
        if not self._queue:
            return np.ones(self.action_space.n, dtype=bool)
        return self._mask(self.sim, self._queue[0]).copy()

    @property
    def simulated_steps(self) -> int:
        """Simulator steps (timesteps) this env has run, over all its episodes: a training run's budget."""
        return self._steps_before + (self.sim.elapsed_steps if self.sim is not None else 0)

    # -------------------------------------------------------------- helpers
    def _advance(self) -> float:
        """Step the simulator until a decision of this view is pending (or the episode ends); return the reward."""
        sim = self.sim
        while not sim.done:
            pending = sim.pending
            own = [d for d in pending if d.kind in self.kinds]
            other = [d for d in pending if d.kind not in self.kinds]
            answers = self.partner.act(sim, other) if other else {}
            if own:
                self._queue = own
                self._answers = answers
                self._obs_queue = list(self._observe(sim, own))
                break
            sim.step(answers)
        if self._train_reward is not None:
            self._train_carry += self._train_reward.collect()
        return self._reward.collect()

    def _current_obs(self):
        return self._obs_queue[0]

    def _terminal_obs(self):
        space = self.observation_space
        if isinstance(space, gym.spaces.Dict):
            return {k: np.zeros(s.shape, dtype=s.dtype) for k, s in space.spaces.items()}
        return np.zeros(space.shape, dtype=space.dtype)

    def _info(self) -> dict:
        d = self._queue[0] if self._queue else None
        return {
            "handle": d.handle if d is not None else -1,
            "kind": int(d.kind) if d is not None else -1,
            "timestep": self.sim.elapsed_steps,
            "level_seed": self.level_seed,
        }
