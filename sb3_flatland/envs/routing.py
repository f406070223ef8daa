"""RoutingView: the MAPF layer as a Gymnasium env (Planned, Deviate or Stop at each decision point)."""

from __future__ import annotations

import gymnasium as gym

from sb3_flatland.envs.base import DecisionView
from sb3_flatland.observations.builders import RoutingObservation
from sb3_flatland.observations.mapf import mapf_space
from sb3_flatland.sim.decisions import DecisionKind, RoutingAction


class RoutingView(DecisionView):
    """One step = one routing decision: ``Discrete(3)`` (0 Planned, 1 Deviate, 2 Stop), MAPF ``[3, 53]`` observation.

    Dispatch decisions are answered by ``partner`` (default ``"greedy"``: dispatch when ready).
    Parameters: see :class:`~sb3_flatland.envs.base.DecisionView`.
    """

    kinds = frozenset({DecisionKind.ROUTING})
    partner_kind = DecisionKind.DISPATCH
    default_partner = "greedy"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.observation_space = mapf_space()
        self.action_space = gym.spaces.Discrete(len(RoutingAction))

    def _start(self, sim) -> None:
        self._builder = RoutingObservation(sim)

    def _observe(self, sim, decisions):
        return self._builder.each(decisions)
