"""Path conflicts between a train waiting to depart and the trains already on the map.

Used by the conflict-aware dispatcher (the paper's MADS initialisation heuristic) and by the MADS
observation: at dispatch time the active trains share their planned paths, which are compared with
the waiting train's top-k candidate paths.

Time model: at speed 1 a train dispatched now stands on path index ``i`` at ``1 + i`` timesteps
from now; an active train stands on index ``j`` of its remaining path at ``j`` timesteps from now
(unhindered). Two trains running over a shared stretch of track in opposite directions at
overlapping times meet head-on — on single track that is a deadlock.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sb3_flatland.sim.simulator import Simulator


@dataclass(frozen=True)
class PathConflict:
    """Overlap of one candidate path with one active train's remaining path.

    :param other: handle of the active train.
    :param dist_conflict: cells along the candidate path to the first shared cell.
    :param n_conflict_cells: number of shared cells.
    :param opposing: the active train runs over the shared cells in the opposite order.
    :param time_overlap: the two trains' occupation times of the shared stretch overlap
        (within the margin), i.e. they would meet there.
    """

    other: int
    dist_conflict: int
    n_conflict_cells: int
    opposing: bool
    time_overlap: bool


class Reservations:
    """Which active trains pass each cell, and when: ``cell -> [(handle, steps from now)]``.

    :param sim: the simulator at the current timestep.
    :param handles: trains to include (default: all on-map trains).
    """

    def __init__(self, sim: Simulator, handles: Sequence[int] | None = None) -> None:
        self.by_cell: dict[int, list[tuple[int, int]]] = defaultdict(list)
        if handles is None:
            handles = np.flatnonzero(sim.positions >= 0).tolist()
        for h in handles:
            self.add(h, sim.planned_path(h), offset=0)

    def add(self, handle: int, path: Sequence[int], offset: int) -> None:
        """Reserve ``path`` (state ids) for ``handle``, standing on index ``j`` at ``offset + j``."""
        by_cell = self.by_cell
        for j, s in enumerate(path):
            by_cell[s // 4].append((handle, offset + j))

    def conflicts(self, path: Sequence[int], offset: int = 1, margin: int = 0, exclude: int = -1) -> list[PathConflict]:
        """Conflicts of a candidate ``path`` (standing on index ``i`` at ``offset + i``) with the reservations."""
        first: dict[int, list[int]] = {}  # handle -> [i_first, t_other_first, i_last, t_other_last, count]
        by_cell = self.by_cell
        for i, s in enumerate(path):
            for h, t in by_cell.get(s // 4, ()):
                if h == exclude:
                    continue
                rec = first.get(h)
                if rec is None:
                    first[h] = [i, t, i, t, 1]
                else:
                    rec[2], rec[3] = i, t
                    rec[4] += 1
        out = []
        for h, (i0, t0, i1, t1, count) in first.items():
            opposing = count > 1 and t1 < t0
            # Own occupation of the shared stretch [offset+i0, offset+i1]; the other's [min(t), max(t)].
            lo, hi = min(t0, t1), max(t0, t1)
            overlap = offset + i0 <= hi + margin and lo <= offset + i1 + margin
            out.append(PathConflict(h, i0, count, opposing, overlap))
        return out


def candidate_paths(sim: Simulator, handle: int, k: int) -> list[list[int]]:
    """The train's planned path from its start followed by up to ``k - 1`` next-shortest loop-free paths."""
    planned = sim.planned_path(handle)
    paths = [planned]
    if k > 1:
        key = sim.tables[handle].targets
        for p in sim.graph.k_shortest_paths(int(sim.start_state[handle]), key, k):
            if p != planned:
                paths.append(p)
            if len(paths) >= k:
                break
    return paths
