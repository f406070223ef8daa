"""The judge's features: what a dispatcher needs to predict whether a train released now will arrive.

One row per waiting train, float32 ``[n_features]``, built from the MADS observation
(:mod:`sb3_flatland.observations.mads`) summarised over the active trains, plus what the MADS observation leaves
out by design: the trains released earlier in the same timestep (the judge releases one train after another, so
each release sees the ones before it) and the train's own speed.

| index | name | meaning |
|---|---|---|
| 0-4 | MADS globals | ``total_trains``, ``map_occupancy``, ``episode_length``, ``remaining_time``, ``dispatch_slack`` |
| 5 | head_on | 1 if the planned (shortest) path meets an active train head-on, else 0 |
| 6 | head_on_paths | fraction of the ``k`` candidate paths that meet an active train head-on |
| 7 | n_head_on | active trains the planned path meets head-on / 10 (clipped at 1) |
| 8 | n_sharing | active trains sharing a cell with the planned path / 10 (clipped at 1) |
| 9 | first_conflict | min over active trains of ``dist_conflict`` on the planned path (1 if none) |
| 10 | first_head_on | the same over the trains met head-on (1 if none) |
| 11 | conflict_cells | shared cells of the planned path, summed over active trains / path length (clipped at 1) |
| 12 | released_head_on | fraction of the ``k`` candidate paths that meet a train released this timestep head-on |
| 13 | released_now | trains released this timestep / trains |
| 14 | waiting | trains not yet departed (and not arrived) / trains |
| 15 | speed | the train's speed (cells per step, 1 for full speed) |
| 16 | travel_time | the train's minimum travel time / T_max (clipped at 10) |
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.observations.mads import GLOBAL_FEATURES, MadsObservation
from sb3_flatland.sim.conflicts import Reservations, candidate_paths
from sb3_flatland.sim.simulator import Simulator

JUDGE_FEATURES = GLOBAL_FEATURES + [
    "head_on", "head_on_paths", "n_head_on", "n_sharing", "first_conflict", "first_head_on", "conflict_cells",
    "released_head_on", "released_now", "waiting", "speed", "travel_time",
]
N_JUDGE_FEATURES = len(JUDGE_FEATURES)
#: Column of ``released_head_on`` and ``released_now``: the two features a release earlier in the timestep changes.
RELEASED_HEAD_ON = JUDGE_FEATURES.index("released_head_on")
RELEASED_NOW = JUDGE_FEATURES.index("released_now")
_DONE = int(TrainState.DONE)


class ReleaseFeatures:
    """Builds the judge's features of waiting trains.

    :param k: candidate paths per train (as the MADS observation and the conflict-aware dispatcher, 2).
    """

    def __init__(self, k: int = 2) -> None:
        if k < 1:
            raise ValueError(f"k={k!r} must be >= 1")
        self.k = k
        self._mads: MadsObservation | None = None

    def build(self, sim: Simulator, handles: Sequence[int]) -> np.ndarray:
        """float32 ``[len(handles), N_JUDGE_FEATURES]`` at the current timestep, before any release of this timestep
        (``released_head_on`` and ``released_now`` are 0; :meth:`with_released` fills them in)."""
        handles = [int(h) for h in handles]
        out = np.zeros((len(handles), N_JUDGE_FEATURES), dtype=np.float32)
        if not handles:
            return out
        n = sim.n_trains
        if self._mads is None or self._mads.n_slots != max(n, 1):  # a slot per train: every active train is seen
            self._mads = MadsObservation(n_slots=max(n, 1), k=self.k)
        obs = self._mads.build_many(sim, handles)
        conf, active = obs["conflicts"], obs["active_mask"] > 0  # [b, slots, k, 3], [b, slots]
        head_on = (conf[..., 2] > 0) & active[:, :, None]  # [b, slots, k]
        shortest = conf[:, :, 0, :]
        sharing = (shortest[..., 1] > 0) & active
        out[:, :5] = obs["global"]
        out[:, 5] = head_on[:, :, 0].any(axis=1)
        out[:, 6] = head_on.any(axis=1).mean(axis=1)
        out[:, 7] = np.minimum(head_on[:, :, 0].sum(axis=1) / 10.0, 1.0)
        out[:, 8] = np.minimum(sharing.sum(axis=1) / 10.0, 1.0)
        out[:, 9] = np.where(sharing, shortest[..., 0], 1.0).min(axis=1, initial=1.0)
        out[:, 10] = np.where(head_on[:, :, 0], shortest[..., 0], 1.0).min(axis=1, initial=1.0)
        out[:, 11] = np.minimum(np.where(active, shortest[..., 1], 0.0).sum(axis=1), 1.0)
        waiting = (sim.departure_step < 0) & (sim.train_states < _DONE)
        out[:, 14] = waiting.sum() / n
        out[:, 15] = sim.speeds[handles]
        out[:, 16] = np.minimum(sim.min_travel_time[handles] / sim.max_episode_steps, 10.0)
        return out

    def with_released(self, sim: Simulator, row: np.ndarray, handle: int, released: Reservations,
                      n_released: int) -> np.ndarray:
        """A copy of ``handle``'s ``row`` with the trains released so far this timestep (``released``, holding
        their planned paths from the next step; ``n_released`` of them) filled in."""
        row = row.copy()
        if n_released:
            row[RELEASED_HEAD_ON] = released.head_on(candidate_paths(sim, handle, self.k), offset=1).mean()
        row[RELEASED_NOW] = n_released / sim.n_trains
        return row
