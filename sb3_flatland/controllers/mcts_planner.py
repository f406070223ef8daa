"""The search: Monte-Carlo tree search over one train's decisions, the other trains following the current policies
(the controller that uses it online is :mod:`~sb3_flatland.controllers.mcts`).

The paper generates its training trajectories with a fixed-budget MCTS (policy logits as priors, Monte-Carlo
returns as value estimates, depth limits and simulation budgets). :class:`MCTSPlanner` searches the pending
decision of one train: the tree's nodes are that train's successive decisions, every other decision (of other
trains, and of this train below the tree) is answered by the current policies, and a simulation ends at the
depth limit (in timesteps below the root) or at the episode's end. Its value is the global reward (the views'
reward, :class:`~sb3_flatland.sim.rewards.GlobalReward`) accrued from the root, undiscounted. Selection is
PUCT (Silver et al. 2017): ``Q + c_puct * P * sqrt(N_parent + 1) / (1 + N)`` over the allowed actions, with
``P`` the policy's masked action probabilities (uniform over the allowed actions for a policy without them)
and ``Q`` the mean return min-max normalised over the tree (as MuZero). There is no value bootstrap at the
depth limit: the imitation-trained policies have no trained critic (behavioural cloning fits the actor only),
so a simulation's value is the reward it accrued.

The simulator is moved only through :meth:`Simulator.snapshot` / :meth:`Simulator.restore` (never a deep copy
of the RailEnv) and is left exactly as it was found.

Simulations repeat each other: with a deterministic policy, two simulations that give the searched train the same
answers run through the same states until those answers differ (about four in five simulated timesteps at level 2
with 16 simulations). The simulator is deterministic given its snapshot and the answers (malfunctions draw from
the env's RNG, which snapshots hold), so a search keeps, per state reached, the policy's answers and the snapshot
after each set of answers, and replays them: a repeated timestep costs a restore, not a policy call and a step.
The searches of several trains of one timestep start from the same state and share what they simulated
(``same_root``). The answers, visits and values are those of simulating every timestep (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller
from sb3_flatland.sim.rewards import GlobalReward, RewardConfig
from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.sim.decisions import Decision
from sb3_flatland.sim.simulator import Simulator


class MCTSConfigError(Sb3FlatlandError, ValueError):
    """A search budget, depth or exploration constant that cannot be used."""


@dataclass(frozen=True)
class MCTSConfig:
    """Search settings.

    :param n_simulations: simulations per searched decision (>= 1).
    :param depth: timesteps simulated below the root at most (>= 1).
    :param c_puct: exploration constant of PUCT (> 0).
    :param reuse: replay timesteps already simulated in this search instead of simulating them again, where the
        policy is :attr:`~sb3_flatland.controllers.base.Controller.stateless` (the same answers, faster: see
        :class:`MCTSPlanner`); False simulates every timestep (to measure what reuse saves).
    """

    n_simulations: int = 32
    depth: int = 30
    c_puct: float = 1.5
    reuse: bool = True

    def __post_init__(self) -> None:
        if int(self.n_simulations) < 1:
            raise MCTSConfigError(f"n_simulations={self.n_simulations} must be >= 1")
        if int(self.depth) < 1:
            raise MCTSConfigError(f"depth={self.depth} must be >= 1")
        if not self.c_puct > 0:
            raise MCTSConfigError(f"c_puct={self.c_puct} must be > 0")


class _Node:
    """One decision of the searched train: priors, visit counts and summed returns per action."""

    __slots__ = ("mask", "prior", "visits", "value_sum", "children")

    def __init__(self, mask: np.ndarray, prior: np.ndarray) -> None:
        self.mask = mask.astype(bool)
        self.prior = prior.astype(np.float64)
        self.visits = np.zeros(len(mask), dtype=np.int64)
        self.value_sum = np.zeros(len(mask), dtype=np.float64)
        self.children: dict[int, _Node] = {}

    def select(self, c_puct: float, lo: float, hi: float) -> int:
        """PUCT over the allowed actions, with returns min-max normalised to [0, 1] by the bounds ``lo``/``hi``
        of every return seen in the tree (MuZero's normalisation: the global reward's differences between
        actions are small against the priors, ~1/n_trains per train); an unvisited action is valued at the
        node's mean return (first-play urgency), not at 0."""
        n = self.visits.sum()
        mean = self.value_sum.sum() / n if n else 0.0
        q = np.divide(self.value_sum, self.visits, out=np.full_like(self.value_sum, mean), where=self.visits > 0)
        q = (q - lo) / (hi - lo) if hi > lo else np.zeros_like(q)
        u = c_puct * self.prior * math.sqrt(n + 1) / (1 + self.visits)
        score = np.where(self.mask, q + u, -np.inf)
        return int(np.argmax(score))


@dataclass
class SearchResult:
    """The outcome of one search.

    :ivar action: the most visited action at the root.
    :ivar visits: int64 ``[A]`` root visit counts; ``q``: float64 ``[A]`` mean returns (0 where unvisited).
    """

    action: int
    visits: np.ndarray
    q: np.ndarray
    simulations: int = 0
    timesteps: int = 0


def part_for(policy: Controller, kind) -> Controller:
    """The part of ``policy`` that answers decisions of ``kind``."""
    from sb3_flatland.controllers.base import HierarchicalController

    if isinstance(policy, HierarchicalController):
        return policy.dispatcher if kind in policy.dispatcher.kinds else policy.router
    return policy


def admissible(policy: Controller, sim: Simulator, decisions: Sequence[Decision]) -> list[Decision]:
    """``decisions`` (of one kind) with the masks ``policy`` itself answers under: a dispatcher within the
    conflict-aware guard (:class:`~sb3_flatland.controllers.guarded.GuardedDispatcher`) never dispatches a train
    the guard holds back, so neither does a search over its decisions."""
    from sb3_flatland.controllers.guarded import GuardedDispatcher, guard_decisions

    part = part_for(policy, decisions[0].kind) if decisions else policy
    if isinstance(part, GuardedDispatcher):
        return guard_decisions(sim, decisions, part.rule)
    return list(decisions)


def policy_priors(policy: Controller, sim: Simulator, decisions: Sequence[Decision]) -> np.ndarray:
    """float64 ``[m, A]``: the action probabilities of ``policy`` for ``decisions`` (of one kind; masked by their
    masks); uniform over the allowed actions when ``policy`` has no probabilities (a heuristic)."""
    from sb3_flatland.controllers.guarded import GuardedDispatcher
    from sb3_flatland.controllers.policy import PolicyController

    masks = np.stack([d.mask for d in decisions]).astype(bool)
    part = part_for(policy, decisions[0].kind)
    if isinstance(part, GuardedDispatcher):
        part = part.inner  # the guard only narrows the masks (see admissible)
    if isinstance(part, PolicyController) and not part.spec.flatland_actions:
        return part.probabilities(sim, decisions)  # masked by the decisions' own (possibly guarded) masks
    return masks / masks.sum(axis=1, keepdims=True)


class MCTSPlanner:
    """Search one train's pending decision with the current policies answering everything else.

    :param policy: answers every decision that is not searched (a :class:`Controller` of both layers, e.g. a
        :class:`~sb3_flatland.controllers.base.HierarchicalController` of the learned MADS and MAPF); its masked
        probabilities are the priors.
    :param config: budget, depth and exploration constant.
    :param reward: weights of the global reward that values a simulation.
    """

    def __init__(self, policy: Controller, config: MCTSConfig = MCTSConfig(), reward: RewardConfig | dict | None = None) -> None:
        self.policy = policy
        self.config = config
        self.reward = RewardConfig.from_dict(reward)
        self._reuse = False  # whether the last search replayed (its caches are then kept for a search from its root)

    def search(self, sim: Simulator, decision: Decision, fixed: Optional[dict] = None, same_root: bool = False) -> SearchResult:
        """Search ``decision`` (pending at ``sim``'s current timestep) and leave ``sim`` as it was.

        :param fixed: answers already chosen for other trains' decisions of this timestep (``{handle: action}``),
            carried out instead of the policy's: trains searched one after the other see each other's choices.
        :param same_root: ``sim`` is in the very state the previous search started from (the caller's promise:
            e.g. the next train of the same timestep), so its simulated timesteps may be replayed too.
        :raises ValueError: if ``decision`` is not pending in ``sim``.
        """
        if all(d.handle != decision.handle or d.kind != decision.kind for d in sim.pending):
            raise ValueError(f"train {decision.handle}'s {decision.kind.name.lower()} decision is not pending")
        root_snap = sim.snapshot()
        t0 = sim.elapsed_steps
        # The states of this search (0: the root) as a tree over the answers given; see the module docstring.
        reuse = self.config.reuse and bool(getattr(self.policy, "stateless", False))
        if not (same_root and reuse and self._reuse):
            self._after: dict[tuple[int, tuple], int] = {}  # (state, answers) -> state after the step
            self._snapshots: list = [root_snap]
            self._answers: dict[tuple[int, tuple], dict[int, int]] = {}  # (state, trains asked) -> policy's answers
        self._reuse = reuse
        (decision,) = admissible(self.policy, sim, [decision])
        root = _Node(decision.mask, policy_priors(self.policy, sim, [decision])[0])
        self._bounds = [math.inf, -math.inf]
        steps = 0
        try:
            for _ in range(self.config.n_simulations):
                sim.restore(root_snap)
                steps += self._simulate(sim, root, decision.handle, t0, dict(fixed or {}))
        finally:
            sim.restore(root_snap)
        q = np.divide(root.value_sum, root.visits, out=np.zeros_like(root.value_sum), where=root.visits > 0)
        visits = root.visits.copy()
        # The most visited action; among equally visited ones the better mean return, then the higher prior, then
        # the policy's own answer: a heuristic's priors are uniform, and a search that sees no difference should
        # leave its answer (not take action 0: Dispatch, which turned a conflict-aware base into greedy dispatching).
        keys = np.stack([-root.prior, -q, -np.where(root.mask, visits, -1)])
        order = np.lexsort(keys)
        tied = [int(a) for a in order if (keys[:, a] == keys[:, order[0]]).all()]
        action = tied[0]
        if len(tied) > 1 and getattr(self.policy, "stateless", False):  # asking a stateful policy moves its state
            own = int(self.policy.act(sim, [decision])[decision.handle])
            action = own if own in tied else action
        return SearchResult(action=action, visits=visits, q=q, simulations=self.config.n_simulations, timesteps=steps)

    def _simulate(self, sim: Simulator, root: _Node, handle: int, t0: int, fixed: dict) -> int:
        """One simulation from the root state; returns the timesteps it simulated."""
        reward = GlobalReward(sim, self.reward)
        horizon = t0 + self.config.depth
        start = sim.elapsed_steps
        value = 0.0
        path: list[tuple[_Node, int]] = []
        in_tree, expanded = True, False
        state = 0  # the root (every simulation starts from its snapshot)
        while not sim.done and sim.elapsed_steps < horizon:
            pending = sim.pending
            own = next((d for d in pending if d.handle == handle), None)
            answers: dict[int, int] = {}
            if own is not None and in_tree:
                node = root
                if path:  # the searched train's next decision, below the last tree edge
                    parent, taken = path[-1]
                    node = parent.children.get(taken)
                    if node is None and not expanded:  # one new node per simulation
                        (own,) = admissible(self.policy, sim, [own])
                        node = parent.children[taken] = _Node(own.mask, policy_priors(self.policy, sim, [own])[0])
                        expanded = True
                if node is None:
                    in_tree = False  # below the tree: the policies answer this train too
                else:
                    a = node.select(self.config.c_puct, *self._bounds)
                    path.append((node, a))
                    answers[handle] = a
            if sim.elapsed_steps == t0:  # the root timestep: the choices already made for other trains
                answers.update({d.handle: fixed[d.handle] for d in pending if d.handle in fixed and d.handle != handle})
            rest = [d for d in pending if d.handle not in answers]
            if not self._reuse:
                if rest:
                    answers.update(self.policy.act(sim, rest))
                sim.step(answers)
            else:
                if rest:
                    asked = (state, tuple(d.handle for d in rest))
                    if asked not in self._answers:
                        self._answers[asked] = self.policy.act(sim, rest)
                    answers.update(self._answers[asked])
                edge = (state, tuple(sorted(answers.items())))
                state = self._after.get(edge, -1)
                if state < 0:
                    sim.step(answers)
                    state = self._after[edge] = len(self._snapshots)
                    self._snapshots.append(sim.snapshot())
                else:
                    sim.restore(self._snapshots[state])
            value += reward.collect()
        for node, a in path:
            node.visits[a] += 1
            node.value_sum[a] += value
        self._bounds = [min(self._bounds[0], value), max(self._bounds[1], value)]
        return sim.elapsed_steps - start
