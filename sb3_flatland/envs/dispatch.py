"""DispatchView: the MADS layer as a Gymnasium env (Dispatch or Wait for each ready off-map train)."""

from __future__ import annotations

import gymnasium as gym

from sb3_flatland.views import VIEWS
from sb3_flatland.envs.base import DecisionView
from sb3_flatland.observations.builders import DispatchObservation
from sb3_flatland.observations.mads import mads_space
from sb3_flatland.sim.decisions import DispatchAction


class DispatchView(DecisionView):
    """One step = one dispatch decision: ``Discrete(2)`` (0 Dispatch, 1 Wait), MADS Dict observation.

    Routing decisions are answered by ``partner`` (default ``"greedy"``: always the planned path).

    :param n_slots: active-train slots of the MADS observation.
    :param k: candidate paths per waiting train.

    Other parameters: see :class:`~sb3_flatland.envs.base.DecisionView`.
    """

    view_spec = VIEWS["dispatch"]

    def __init__(self, *args, n_slots: int = 80, k: int = 2, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.n_slots, self.k = n_slots, k
        self.observation_space = mads_space(n_slots, k)
        self.action_space = gym.spaces.Discrete(len(DispatchAction))

    def _start(self, sim) -> None:
        self._builder = DispatchObservation(sim, n_slots=self.n_slots, k=self.k)

    def _observe(self, sim, decisions):
        return self._builder.each(decisions)
