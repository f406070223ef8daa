"""MonolithicView: one policy over Flatland's five actions for every decision, on and off the map.

The paper's monolithic RL baseline (and the source of its action-distribution analysis): the same
decisions as the two layers (ready off-map trains, on-map trains at decision points), but one
policy, one observation format and Flatland's actions — dispatching is MOVE_FORWARD off the map.
Masks: see :mod:`sb3_flatland.sim.monolithic_actions`.
"""

from __future__ import annotations

import gymnasium as gym

from sb3_flatland.views import VIEWS
from sb3_flatland.envs.base import DecisionView
from sb3_flatland.observations.builders import MonolithicObservation
from sb3_flatland.observations.mapf import mapf_space
from sb3_flatland.observations.monolithic import monolithic_space
from sb3_flatland.sim.monolithic_actions import N_FLATLAND_ACTIONS, flatland_mask, to_decision_action


class MonolithicView(DecisionView):
    """One step = one decision of any train: ``Discrete(5)`` Flatland actions, float32 ``[60]`` observation."""

    view_spec = VIEWS["monolithic"]

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.observation_space = monolithic_space(mapf_space())
        self.action_space = gym.spaces.Discrete(N_FLATLAND_ACTIONS)

    def _start(self, sim) -> None:
        self._builder = MonolithicObservation(sim)

    def _observe(self, sim, decisions):
        return self._builder.each(decisions)

    def _mask(self, sim, decision):
        return flatland_mask(sim, decision)

    def _to_sim_action(self, sim, decision, action):
        return to_decision_action(sim, decision, action)
