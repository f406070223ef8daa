"""MADS (dispatching) observation: global features plus path conflicts with the active trains.

At dispatch time the active trains share their planned paths, which are compared with the waiting
train's top-k candidate paths (paper, "Method" and "Agent Architecture"). The observation is a
``gymnasium.spaces.Dict``:

``global`` float32 ``[5]``

| index | name | meaning |
|---|---|---|
| 0 | total_trains | trains in the episode / 100 |
| 1 | map_occupancy | trains on the map / trains |
| 2 | episode_length | T_max / 200 |
| 3 | remaining_time | (T_max - now) / T_max |
| 4 | dispatch_slack | (T_max - now - minimum travel time) / T_max: how long this train can still wait before it can no longer arrive (it is cancelled once this is negative). The one feature beyond the paper's four: Wait trades exactly against it. |

``conflicts`` float32 ``[n_slots, k, 3]``: for active-train slot ``i`` and candidate path ``j`` of
the waiting train (``j = 0`` its planned shortest path, then the next-shortest loop-free paths):

| index | name | meaning |
|---|---|---|
| 0 | dist_conflict | cells along path ``j`` to the first cell shared with train ``i``'s remaining planned path / path length (1 if none) |
| 1 | n_conflict_cells | shared cells / path length |
| 2 | head_on | 1 if train ``i`` runs over the shared cells in the opposite direction at overlapping times (they would meet head-on), else 0 |

``active_mask`` float32 ``[n_slots]``: 1 where the slot holds an active (on-map) train. Slots are
filled with the active trains in handle order; with more active trains than slots, those that
conflict with the candidate paths soonest are kept. Missing candidate paths (fewer than ``k``) have
all-zero features (and ``dist_conflict`` 1).

Decisions of one timestep are simultaneous: the observation does not include trains dispatched
earlier in the same timestep, so all pending trains can be observed (and decided) in one batch.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from sb3_flatland.sim.conflicts import Reservations, candidate_paths
from sb3_flatland.sim.simulator import Simulator

N_GLOBAL = 5
N_CONFLICT = 3
GLOBAL_FEATURES = ["total_trains", "map_occupancy", "episode_length", "remaining_time", "dispatch_slack"]
CONFLICT_FEATURES = ["dist_conflict", "n_conflict_cells", "head_on"]


def mads_space(n_slots: int = 80, k: int = 2) -> gym.spaces.Dict:
    """The MADS observation space for ``n_slots`` active-train slots and ``k`` candidate paths."""
    return gym.spaces.Dict(
        {
            "global": gym.spaces.Box(low=-1.0, high=np.inf, shape=(N_GLOBAL,), dtype=np.float32),
            "conflicts": gym.spaces.Box(low=0.0, high=1.0, shape=(n_slots, k, N_CONFLICT), dtype=np.float32),
            "active_mask": gym.spaces.Box(low=0.0, high=1.0, shape=(n_slots,), dtype=np.float32),
        }
    )


class MadsObservation:
    """Builds MADS observations of waiting trains from a :class:`Simulator`.

    :param n_slots: active-train slots (fixed so that mini-batches stack; 80 fits every paper level).
    :param k: candidate paths per waiting train (the paper uses 2).
    """

    def __init__(self, n_slots: int = 80, k: int = 2) -> None:
        if n_slots < 1 or k < 1:
            raise ValueError(f"n_slots={n_slots!r} and k={k!r} must be >= 1")
        self.n_slots = n_slots
        self.k = k
        self.space = mads_space(n_slots, k)
        self._cache_key: tuple | None = None
        self._reservations: Reservations | None = None

    def _reservations_for(self, sim: Simulator) -> Reservations:
        # Shared by all waiting trains of a timestep.
        key = (id(sim), sim.elapsed_steps, sim.positions.tobytes())
        if key != self._cache_key:
            self._reservations = Reservations(sim)
            self._cache_key = key
        return self._reservations

    def build(self, sim: Simulator, handle: int) -> dict[str, np.ndarray]:
        """Observation of the off-map train ``handle`` at the current timestep."""
        return {key: value[0] for key, value in self.build_many(sim, [handle]).items()}

    def build_many(self, sim: Simulator, handles) -> dict[str, np.ndarray]:
        """Stacked observations ``{key: [len(handles), ...]}`` of several waiting trains.

        All candidate paths of all the trains are matched against the reservations in one pass.
        """
        handles = np.asarray(handles, dtype=np.int64).reshape(-1)
        b, n, t_max, now = handles.size, sim.n_trains, sim.max_episode_steps, sim.elapsed_steps
        active = np.flatnonzero(sim.positions >= 0)
        glob = np.empty((b, N_GLOBAL), dtype=np.float32)
        glob[:, 0] = n / 100.0
        glob[:, 1] = active.size / n
        glob[:, 2] = t_max / 200.0
        glob[:, 3] = (t_max - now) / t_max
        glob[:, 4] = (t_max - now - np.minimum(sim.min_travel_time[handles], 10 * t_max)) / t_max
        feats = np.zeros((b, active.size, self.k, N_CONFLICT), dtype=np.float32)
        feats[..., 0] = 1.0
        slot_of = np.full(n, -1, dtype=np.int64)
        slot_of[active] = np.arange(active.size)
        paths, row, col = [], [], []
        for i, h in enumerate(handles.tolist()):
            for j, path in enumerate(candidate_paths(sim, h, self.k)):
                paths.append(path)
                row.append(i)
                col.append(j)
        if paths:
            row, col = np.asarray(row), np.asarray(col)
            length = np.maximum(np.fromiter((len(p) for p in paths), np.int64, len(paths)), 1)
            pid, other, dist, n_cells, opposing, overlap = self._reservations_for(sim).matches(
                paths, offset=1, exclude=handles[row])
            r, c, slot, ln = row[pid], col[pid], slot_of[other], length[pid]
            feats[r, slot, c, 0] = dist / ln
            feats[r, slot, c, 1] = np.minimum(n_cells / ln, 1.0)
            feats[r, slot, c, 2] = opposing & overlap
        if active.size > self.n_slots:
            keep = np.sort(np.argsort(feats[..., 0].min(axis=2), axis=1, kind="stable")[:, : self.n_slots], axis=1)
            feats = np.take_along_axis(feats, keep[:, :, None, None], axis=1)
        kept = feats.shape[1]
        conflicts = np.zeros((b, self.n_slots, self.k, N_CONFLICT), dtype=np.float32)
        conflicts[..., 0] = 1.0
        conflicts[:, :kept] = feats
        mask = np.zeros((b, self.n_slots), dtype=np.float32)
        mask[:, :kept] = 1.0
        return {"global": glob, "conflicts": conflicts, "active_mask": mask}
