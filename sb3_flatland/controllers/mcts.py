"""The ``mcts(SIMS,DEPTH[,CONFIDENT]):SPEC`` controller: the MCTS planner (:mod:`~sb3_flatland.controllers.mcts_planner`,
the search itself) used online, searching the decisions of a base controller.

Every pending decision with a choice is searched, one after the other (each search sees the choices made
before it in the same timestep), by :class:`~sb3_flatland.controllers.mcts_planner.MCTSPlanner` with the
base controller ``SPEC`` (e.g. ``maze``, or ``DISPATCHER+ROUTER`` of learned models) as the prior and as the
policy of every train outside the tree; decisions with a single allowed action take it. ``mcts:SPEC`` uses the
default budget (16 simulations, depth 20 timesteps).

``CONFIDENT`` (a probability in (0, 1], default 1: search every decision with a choice) skips the search
where the prior is already confident: a decision whose most likely allowed action has a prior probability of
at least ``CONFIDENT`` takes that action. A trained policy is confident at most of its decisions (a train
running on along its plan, a waiting train the guard holds back), so ``mcts(8,10,0.9):maze`` spends its budget
where the policy hesitates. With a heuristic base (uniform priors) every decision with a choice is searched.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller, FlatlandController
from sb3_flatland.sim.decisions import Decision, DecisionKind
from sb3_flatland.sim.simulator import Simulator

DEFAULT_SIMULATIONS, DEFAULT_DEPTH, DEFAULT_CONFIDENT = 16, 20, 1.0


class MCTSController(Controller):
    """Search every pending decision with a choice (see the module docstring).

    :param base: the prior and roll-out policy (a decision-level controller of both layers).
    :param n_simulations: simulations per decision; ``depth``: timesteps below the root.
    :param confident: a decision whose top prior probability is at least this is not searched (1: search all).
    :ivar searches: decisions searched since the last :meth:`reset`; ``skipped``: decisions with a choice
        answered by a confident prior.
    """

    def __init__(self, base: Controller, n_simulations: int = DEFAULT_SIMULATIONS, depth: int = DEFAULT_DEPTH,
                 name: str | None = None, confident: float = DEFAULT_CONFIDENT) -> None:
        from sb3_flatland.controllers.mcts_planner import MCTSConfig, MCTSConfigError, MCTSPlanner

        if isinstance(base, FlatlandController):
            raise TypeError(f"{base!r} acts on Flatland actions; MCTS needs a decision-level base controller")
        if not 0.0 < float(confident) <= 1.0:
            raise MCTSConfigError(f"confident={confident} must be a probability in (0, 1]")
        self.base = base
        self.confident = float(confident)
        self.planner = MCTSPlanner(base, MCTSConfig(n_simulations=n_simulations, depth=depth))
        self.name = name or f"mcts({n_simulations},{depth}):{base.name}"
        self.searches = self.skipped = 0

    def reset(self, sim: Simulator) -> None:
        check_priors(self.base, sim.decision_set)
        self.base.reset(sim)
        self.searches = self.skipped = 0

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        from sb3_flatland.controllers.guarded import GuardedDispatcher
        from sb3_flatland.controllers.mcts_planner import admissible, part_for, policy_priors

        out: dict[int, int] = {}
        narrowed: list[Decision] = []
        confident: dict[int, int] = {}
        for kind in (DecisionKind.ROUTING, DecisionKind.DISPATCH):  # as HierarchicalController; one batched prior per layer
            if not any(d.kind == kind for d in decisions):
                continue
            group = admissible(self.base, sim, [d for d in decisions if d.kind == kind])
            narrowed += group
            choice = [d for d in group if d.mask.sum() > 1]
            if choice and self.confident < 1.0:
                p = policy_priors(self.base, sim, choice)
                confident.update({d.handle: int(p[i].argmax()) for i, d in enumerate(choice) if p[i].max() >= self.confident})
        searched_here = False
        for d in narrowed:  # one after the other, each search seeing the choices made before it
            if d.mask.sum() == 1:
                out[d.handle] = int(np.flatnonzero(d.mask)[0])
            elif d.handle in confident:
                out[d.handle] = confident[d.handle]
                self.skipped += 1
            else:  # the searches of one timestep start from the same state: later ones replay the earlier ones' steps
                out[d.handle] = self.planner.search(sim, d, out, same_root=searched_here).action
                self.searches += 1
                searched_here = True
        dispatcher = part_for(self.base, DecisionKind.DISPATCH)
        if isinstance(dispatcher, GuardedDispatcher):  # as the guard: trains dispatched just now count as active
            dispatches = {d.handle: out[d.handle] for d in narrowed if d.kind == DecisionKind.DISPATCH}
            out.update(dispatcher.rule.gate(sim, dispatches))
        return out


def check_priors(base: Controller, decision_set: str) -> None:
    """Refuse a base controller whose trained models were trained under another decision set than the
    simulator's: their probabilities would be priors over decisions they never saw.

    :raises PartnerModelError: naming the model, its decision set and the simulator's.
    """
    from sb3_flatland.controllers.base import HierarchicalController
    from sb3_flatland.controllers.guarded import GuardedDispatcher
    from sb3_flatland.controllers.policy import PolicyController
    from sb3_flatland.errors import PartnerModelError
    from sb3_flatland.sim.decision_sets import DECISION_SET_ATTR, LEGACY_DECISION_SET

    parts = [base]
    while parts:
        part = parts.pop()
        if isinstance(part, HierarchicalController):
            parts += [part.dispatcher, part.router]
        elif isinstance(part, GuardedDispatcher):
            parts.append(part.inner)
        elif isinstance(part, PolicyController):
            trained = str(getattr(part.model, DECISION_SET_ATTR, LEGACY_DECISION_SET))
            if trained != decision_set:
                raise PartnerModelError(f"MCTS prior {part.name!r} was trained under decision set {trained!r}, but the "
                                        f"simulator asks the decisions of {decision_set!r}")
