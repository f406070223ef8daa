"""Greedy heuristics: dispatch as soon as possible, always follow the planned shortest path."""

from __future__ import annotations

from typing import Sequence

from sb3_flatland.controllers.base import Controller
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

_DISPATCH, _PLANNED = int(DispatchAction.DISPATCH), int(RoutingAction.PLANNED)


class GreedyDispatcher(Controller):
    """Dispatch every train as soon as it is asked (it is asked only when it can still arrive in time) and the mask
    allows it (under the shield it may not)."""

    kinds = frozenset({DecisionKind.DISPATCH})
    name = "greedy_dispatch"
    stateless = True

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        return {d.handle: d.or_hold(_DISPATCH) for d in decisions}


class GreedyRouter(Controller):
    """Always take the planned shortest path; never deviate, and stop only where the mask (the shield) forbids it."""

    kinds = frozenset({DecisionKind.ROUTING})
    name = "greedy_route"
    stateless = True

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        return {d.handle: d.or_hold(_PLANNED) for d in decisions}
