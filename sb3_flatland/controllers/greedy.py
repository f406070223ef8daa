"""Greedy heuristics: dispatch as soon as possible, always follow the planned shortest path."""

from __future__ import annotations

from typing import Sequence

from sb3_flatland.controllers.base import Controller
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

_DISPATCH, _PLANNED = int(DispatchAction.DISPATCH), int(RoutingAction.PLANNED)


class GreedyDispatcher(Controller):
    """Dispatch every train as soon as it is asked (it is asked only when it can still arrive in time)."""

    kinds = frozenset({DecisionKind.DISPATCH})
    name = "greedy_dispatch"
    stateless = True

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        return dict.fromkeys([d.handle for d in decisions], _DISPATCH)


class GreedyRouter(Controller):
    """Always take the planned shortest path; never deviate, never stop."""

    kinds = frozenset({DecisionKind.ROUTING})
    name = "greedy_route"
    stateless = True

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        return dict.fromkeys([d.handle for d in decisions], _PLANNED)
