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
    """Which active trains pass each cell, and when (``steps from now``), as arrays sorted by cell.

    :param sim: the simulator at the current timestep.
    :param handles: trains to include (default: all on-map trains).
    """

    def __init__(self, sim: Simulator, handles: Sequence[int] | None = None) -> None:
        if handles is None:
            handles = np.flatnonzero(sim.positions >= 0).tolist()
        # (cells, handle, offset) in insertion order; cell arrays may be the simulator's read-only cached ones.
        handles = [int(h) for h in handles]
        self._parts: list[tuple[np.ndarray, int, int]] = list(zip(sim.planned_cells(handles), handles, [0] * len(handles)))
        self._sorted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def add(self, handle: int, path: Sequence[int], offset: int) -> None:
        """Reserve ``path`` (state ids) for ``handle``, standing on index ``j`` at ``offset + j``."""
        self._parts.append((np.asarray(path, dtype=np.int64) // 4, int(handle), int(offset)))
        self._sorted = None

    def _index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """int64 ``[m]`` cells (sorted), handles and times of every reserved visit; insertion order within a cell."""
        if self._sorted is None:
            if self._parts:
                parts = self._parts
                lens = np.fromiter((c.size for c, _, _ in parts), np.int64, len(parts))
                cells = np.concatenate([c for c, _, _ in parts])
                handles = np.repeat(np.fromiter((h for _, h, _ in parts), np.int64, len(parts)), lens)
                # index within its part, plus the part's offset
                start = np.cumsum(lens) - lens - np.fromiter((o for _, _, o in parts), np.int64, len(parts))
                times = np.arange(cells.size, dtype=np.int64) - np.repeat(start, lens)
            else:
                cells = handles = times = np.zeros(0, dtype=np.int64)
            order = np.argsort(cells, kind="stable")
            self._sorted = (cells[order], handles[order], times[order])
        return self._sorted

    def matches(
        self, paths: Sequence[Sequence[int]], offset: int = 1, margin: int = 0, exclude: Sequence[int] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every (candidate path, reserved train) pair that shares a cell, all paths matched in one pass.

        :param paths: state-id paths; a train on path ``p`` stands on index ``i`` at ``offset + i``.
        :param margin: timesteps by which two occupations may miss each other and still count as overlapping.
        :param exclude: per path, a handle whose reservations it ignores (-1: none); default none.
        :return: ``(path, other, dist_conflict, n_conflict_cells, opposing, time_overlap)``: int64 ``[m]`` x 4 and
            bool ``[m]`` x 2, one entry per pair, by path, then in the order the path meets the trains.
        """
        cells, handles, times = self._index()
        lens = np.fromiter((len(p) for p in paths), np.int64, len(paths))
        empty = np.zeros(0, dtype=np.int64)
        none = (empty,) * 4 + (empty.astype(bool),) * 2
        if cells.size == 0 or lens.sum() == 0:
            return none
        pc = np.concatenate([np.asarray(p, dtype=np.int64) for p in paths]) // 4
        pid = np.repeat(np.arange(len(paths)), lens)
        pos = np.arange(pc.size) - np.repeat(np.cumsum(lens) - lens, lens)  # index within its path
        lo = np.searchsorted(cells, pc, side="left")
        cnt = np.searchsorted(cells, pc, side="right") - lo
        # Every match in path order, then insertion order: its index in the sorted reservation arrays.
        idx = np.arange(int(cnt.sum())) + np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
        m_pid, m_pos, h, t = np.repeat(pid, cnt), np.repeat(pos, cnt), handles[idx], times[idx]
        if exclude is not None:
            keep = h != np.asarray(exclude, dtype=np.int64)[m_pid]
            m_pid, m_pos, h, t = m_pid[keep], m_pos[keep], h[keep], t[keep]
        if h.size == 0:
            return none
        first, last, count = _runs(m_pid * (int(handles.max()) + 1) + h)
        order = np.argsort(first)  # first matches are distinct and in match order: by path, then meeting order
        first, last, count = first[order], last[order], count[order]
        i0 = m_pos[first]
        opposing, overlap = _meeting(i0, m_pos[last], t[first], t[last], count, offset, margin)
        return m_pid[first], h[first], i0, count, opposing, overlap

    def conflict_arrays(
        self, path: Sequence[int], offset: int = 1, margin: int = 0, exclude: int = -1
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The fields of :meth:`conflicts` as arrays, one entry per conflicting train (vectorised).

        :return: ``(other, dist_conflict, n_conflict_cells, opposing, time_overlap)``: int64, int64, int64, bool,
            bool arrays ``[n_conflicts]``, in the order the path meets the trains.
        """
        return self.matches([path], offset, margin, [exclude])[1:]

    def conflicts(self, path: Sequence[int], offset: int = 1, margin: int = 0, exclude: int = -1) -> list[PathConflict]:
        """Conflicts of a candidate ``path`` (standing on index ``i`` at ``offset + i``) with the reservations.

        One per active train sharing a cell with the path, in the order the path meets them.
        """
        other, dist, n, opposing, overlap = self.conflict_arrays(path, offset, margin, exclude)
        return [PathConflict(*row) for row in zip(other.tolist(), dist.tolist(), n.tolist(), opposing.tolist(), overlap.tolist())]

    def head_on(self, paths: Sequence[Sequence[int]], offset: int = 1, margin: int = 0) -> np.ndarray:
        """bool ``[len(paths)]``: per candidate path, whether it meets a reserved train head-on (an opposing
        conflict at overlapping times) -- the conflict-aware rule, every path at once: the guard asks this for
        every waiting train at every timestep, MCTS's roll-outs at every simulated one.
        """
        out = np.zeros(len(paths), dtype=bool)
        pid, _, _, _, opposing, overlap = self.matches(paths, offset, margin)
        out[pid[opposing & overlap]] = True
        return out


def _runs(key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """int64 ``[n_distinct]`` each: the index of every distinct value's first and last occurrence in ``key`` and its
    count, by ascending value. One stable sort (two np.unique calls took three); the matches come in match order,
    so first and last are a train's first and last meeting with a path."""
    o = np.argsort(key, kind="stable")
    ks = key[o]
    starts = np.flatnonzero(np.concatenate(([True], ks[1:] != ks[:-1])))
    ends = np.append(starts[1:], ks.size) - 1
    return o[starts], o[ends], ends - starts + 1


def _meeting(i0, i1, t0, t1, count, offset: int, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """(opposing, time_overlap), bool arrays: a train's first and last shared cells at path indices ``i0``, ``i1``
    and its own times ``t0``, ``t1`` there (``count`` shared cells)."""
    opposing = (count > 1) & (t1 < t0)
    # Own occupation of the shared stretch [offset+i0, offset+i1]; the other's [min(t), max(t)].
    overlap = (offset + i0 <= np.maximum(t0, t1) + margin) & (np.minimum(t0, t1) <= offset + i1 + margin)
    return opposing, overlap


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
