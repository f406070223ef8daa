"""TimestepView: one env step answers every pending decision of one simulator timestep (both layers).

The observation is the padded conflict graph of the timestep (:mod:`sb3_flatland.observations.conflict_graph`),
the action a ``MultiDiscrete([3] * n_slots)``: slot ``i`` answers train ``i``'s pending decision (routing: 0
Planned, 1 Deviate, 2 Stop; dispatch: 0 Dispatch, 1 Wait). Slots without a pending decision allow only 0, which is
never carried out. :meth:`TimestepView.action_masks` is the flat ``[n_slots * 3]`` mask MaskablePPO reads. The reward
is the same global reward as in the single-train views, accrued over the timesteps this step simulates.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from sb3_flatland.views import VIEWS
from sb3_flatland.envs.base import DecisionView, allowed_action
from sb3_flatland.errors import EpisodeFinishedError, InvalidActionError
from sb3_flatland.observations.builders import TimestepObservation
from sb3_flatland.observations.conflict_graph import (
    DEFAULT_HORIZON, DEFAULT_K, DEFAULT_SLOTS, N_SLOT_ACTIONS, ConflictGraphError, conflict_graph_space, slot_masks,
)


class TimestepView(DecisionView):
    """Both layers, one timestep per step.

    :param n_slots: train slots (>= the level's trains; 80 serves every paper level).
    :param k: neighbours per train in the graph.
    :param horizon: look-ahead of the graph in cells.
    :param mapf_layout: layout of the nodes' MAPF vectors.
    Other parameters: see :class:`~sb3_flatland.envs.base.DecisionView` (no partner: it decides both layers).
    """

    view_spec = VIEWS["timestep"]
    per_train_steps = False

    def __init__(self, *args, n_slots: int = DEFAULT_SLOTS, k: int = DEFAULT_K, horizon: int = DEFAULT_HORIZON,
                 mapf_layout: str = "look_through", **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if n_slots < self.level.n_trains:
            raise ConflictGraphError(f"n_slots={n_slots} cannot hold the {self.level.n_trains} trains of level {self.level.name}")
        self.n_slots, self.k, self.horizon, self.mapf_layout = int(n_slots), int(k), int(horizon), mapf_layout
        self.observation_space = conflict_graph_space(self.n_slots, self.k)
        self.action_space = gym.spaces.MultiDiscrete([N_SLOT_ACTIONS] * self.n_slots)

    def _start(self, sim) -> None:
        self._builder = TimestepObservation(sim, n_slots=self.n_slots, k=self.k, horizon=self.horizon,
                                            mapf_layout=self.mapf_layout)

    def _observe(self, sim, decisions):
        return [self._builder.one(decisions)]

    def step(self, action):
        if not self._queue:
            raise EpisodeFinishedError("the episode is over; call reset()")
        a = np.asarray(action)
        if a.shape != (self.n_slots,) or not np.issubdtype(a.dtype, np.integer):
            raise InvalidActionError(f"the action must be {self.n_slots} integers, one per train slot; got {action!r}")
        for d in self._queue:
            self._answers[d.handle] = allowed_action(int(a[d.handle]), d.mask, self.masked_action, f"train {d.handle}")
        self._queue, self._obs_queue = [], []
        reward = self._carry + self._finish_timestep()
        self._carry = 0.0
        return self._step_result(reward)

    def action_masks(self) -> np.ndarray:
        """bool ``[n_slots * 3]``: per slot, the allowed actions of its pending decision (only 0 without one)."""
        return slot_masks(self._queue, self.n_slots).reshape(-1)

    def _info(self) -> dict:
        info = super()._info()
        info["handles"] = [d.handle for d in self._queue]
        return info
