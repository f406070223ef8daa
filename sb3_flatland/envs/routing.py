"""RoutingView: the MAPF layer as a Gymnasium env (Planned, Deviate or Stop at each decision point)."""

from __future__ import annotations

import gymnasium as gym

from sb3_flatland.controllers.plan_beside import PlanBeside
from sb3_flatland.views import VIEWS
from sb3_flatland.envs.base import DecisionView
from sb3_flatland.errors import UnknownNameError
from sb3_flatland.observations.builders import RoutingObservation
from sb3_flatland.observations.mapf import MAPF_LAYOUTS, mapf_space
from sb3_flatland.sim.decisions import RoutingAction


class RoutingView(DecisionView):
    """One step = one routing decision: ``Discrete(3)`` (0 Planned, 1 Deviate, 2 Stop), MAPF ``[3, 53]`` observation
    (``[4, 53]`` in the ``plan`` layout).

    Dispatch decisions are answered by ``partner`` (default ``"greedy"``: dispatch when ready).
    :param mapf_layout: the MAPF observation layout, ``"paper"`` (default), ``"look_through"`` or ``"plan"``
        (:mod:`sb3_flatland.observations.mapf`; ``plan`` runs the rescheduler beside the router,
        :class:`~sb3_flatland.controllers.plan_beside.PlanBeside`, and shows its plan for the deciding train).
        Other parameters: see :class:`~sb3_flatland.envs.base.DecisionView`.
    """

    view_spec = VIEWS["routing"]

    def __init__(self, *args, mapf_layout: str = "paper", **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if mapf_layout not in MAPF_LAYOUTS:
            raise UnknownNameError(f"unknown mapf_layout {mapf_layout!r}; known: {', '.join(MAPF_LAYOUTS)}")
        self.mapf_layout = mapf_layout
        self.observation_space = mapf_space(mapf_layout)
        self.action_space = gym.spaces.Discrete(len(RoutingAction))

    def _start(self, sim) -> None:
        self._builder = RoutingObservation(sim, layout=self.mapf_layout, plan=PlanBeside.for_layout(self.mapf_layout))

    def _observe(self, sim, decisions):
        return self._builder.each(decisions)
