"""The one controller interface: answer the simulator's pending decisions.

A controller never touches Flatland directly (except :class:`FlatlandController`, which wraps a
Flatland-level policy such as the Deadlock-Avoidance baseline and drives :meth:`Simulator.step_raw`).
Dispatchers answer DISPATCH decisions, routers ROUTING decisions; :class:`HierarchicalController`
composes one of each, as the paper's semi-hierarchical loop does.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Sequence

import numpy as np

from sb3_flatland.errors import InvalidActionError
from sb3_flatland.sim.decisions import Decision, DecisionKind
from sb3_flatland.sim.simulator import Simulator


class Controller(ABC):
    """Answers pending decisions of a :class:`Simulator`.

    :cvar uses_decisions: True for decision-level controllers (the simulator skips timesteps without
        decisions); False for Flatland-level ones, which act every timestep via ``flatland_actions``.
    :cvar kinds: the decision kinds this controller can answer.
    """

    uses_decisions: bool = True
    kinds: frozenset = frozenset({DecisionKind.DISPATCH, DecisionKind.ROUTING})
    name: str = "controller"
    #: True when :meth:`act`'s answers are a function of the simulator's state and the decisions alone (no memory
    #: of earlier calls, no randomness): a tree search may then reuse an answer it got in the same state.
    stateless: bool = False

    def reset(self, sim: Simulator) -> None:
        """Called once at the start of each episode, before the first decision."""

    @abstractmethod
    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        """Return ``{handle: action}`` for every decision in ``decisions`` (all of one simulator timestep)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class HierarchicalController(Controller):
    """A dispatcher for off-map trains and a router for on-map trains.

    :param dispatcher: answers DISPATCH decisions.
    :param router: answers ROUTING decisions.
    """

    def __init__(self, dispatcher: Controller, router: Controller, name: str | None = None) -> None:
        if DecisionKind.DISPATCH not in dispatcher.kinds:
            raise TypeError(f"{dispatcher!r} cannot answer dispatch decisions")
        if DecisionKind.ROUTING not in router.kinds:
            raise TypeError(f"{router!r} cannot answer routing decisions")
        self.dispatcher = dispatcher
        self.router = router
        self.name = name or f"{dispatcher.name}+{router.name}"

    @property
    def stateless(self) -> bool:
        return self.dispatcher.stateless and self.router.stateless

    def reset(self, sim: Simulator) -> None:
        self.dispatcher.reset(sim)
        self.router.reset(sim)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        dispatch = [d for d in decisions if d.kind == DecisionKind.DISPATCH]
        routing = [d for d in decisions if d.kind == DecisionKind.ROUTING]
        actions: dict[int, int] = {}
        # Routing first: dispatchers may look at where on-map trains are heading this timestep.
        if routing:
            actions.update(self.router.act(sim, routing))
        if dispatch:
            actions.update(self.dispatcher.act(sim, dispatch))
        return actions

    def __repr__(self) -> str:
        return f"HierarchicalController({self.dispatcher!r}, {self.router!r})"


class FlatlandController(Controller):
    """A policy that outputs Flatland actions for every train every timestep (no decision layer)."""

    uses_decisions = False

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        raise InvalidActionError(f"{self!r} acts on Flatland actions; drive it with flatland_actions() and Simulator.step_raw")

    @abstractmethod
    def flatland_actions(self, sim: Simulator) -> dict[int, int]:
        """``{handle: RailEnvActions value}`` for the current timestep."""


class RandomController(Controller):
    """Uniformly random among the allowed actions of each decision (seeded).

    :param seed: seed of the controller's own RNG.
    :param kinds: which decision kinds it answers (both by default).
    """

    name = "random"

    def __init__(self, seed: int = 0, kinds: frozenset | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        if kinds is not None:
            self.kinds = frozenset(kinds)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        return {d.handle: int(self.rng.choice(np.flatnonzero(d.mask))) for d in decisions}
