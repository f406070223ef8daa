"""The section model of a map: the track between junctions, and where two opposing trains can pass each other.

Every rail cell is a *junction cell* (its tracks reach three or four neighbours: a switch or a crossing,
:attr:`~sb3_flatland.sim.rail_graph.RailGraph.is_junction_cell`) or a *line cell* (two neighbours; one at a dead
end). Line cells linked by track form *lines*: track without a switch, so two trains on one line running towards
each other can never pass. Junction cells linked by track form *junction clusters* (a station throat, a
crossover). A line joins the clusters at its two ends, or ends in a dead end (a spur, a platform end).

Each section has one kind:

- ``JUNCTION``: a junction cell.
- ``SINGLE``: a line that is the only one between its two ends: opposing trains that both enter it meet head-on.
- ``PARALLEL``: one of two or more lines between the same two clusters (double track, a passing loop, parallel
  platforms): an oncoming train can be passed, one on each line.

The shield (:mod:`sb3_flatland.sim.shield`) does not need the kinds (it compares the trains' routes edge by edge,
which finds the same places and also where two routes share a line of a double track); they are what a reader
looks at to see why it holds trains where it does, together with the holds of each decision set on every section.
"""

from __future__ import annotations

import enum
import heapq
import weakref
from dataclasses import dataclass

import numpy as np

from sb3_flatland.sim.decision_sets import decision_states
from sb3_flatland.sim.rail_graph import DIRECTION_OFFSETS, RailGraph


class SectionKind(enum.IntEnum):
    """What a section of the map is (see the module docstring)."""

    JUNCTION = 0
    SINGLE = 1
    PARALLEL = 2


@dataclass(frozen=True)
class Sections:
    """The sections of one map (static; :func:`sections` caches them per rail graph).

    :ivar cell_section: int64 ``[height * width]``, the section of each cell (-1: no rail).
    :ivar kind: int8 ``[n_sections]``, a :class:`SectionKind` per section.
    :ivar n_cells: int64 ``[n_sections]``, cells per section.
    :ivar dead_end: bool ``[n_sections]``, a line ending in a dead end.
    :ivar ends: per section, the junction clusters at its ends (a sorted tuple of cluster ids; empty for a junction
        cell, one entry for a line with a dead end or both ends in one cluster).
    :ivar cluster: int64 ``[height * width]``, the junction cluster of each junction cell (-1 elsewhere).
    """

    cell_section: np.ndarray
    kind: np.ndarray
    n_cells: np.ndarray
    dead_end: np.ndarray
    ends: tuple[tuple[int, ...], ...]
    cluster: np.ndarray

    @property
    def n_sections(self) -> int:
        return len(self.kind)

    def holds(self, graph: RailGraph, decision_set: str) -> np.ndarray:
        """int64 ``[n_sections]``: the holding states of ``decision_set`` on each section (states where a train on the
        map is asked, and so can be held)."""
        is_hold = decision_states(graph, decision_set).reshape(-1, 4).sum(axis=1)
        rail = self.cell_section >= 0
        return np.bincount(self.cell_section[rail], weights=is_hold[rail], minlength=self.n_sections).astype(np.int64)

    def cells_by_kind(self) -> dict[str, int]:
        """Rail cells per kind name."""
        per = np.bincount(self.kind.astype(np.int64), weights=self.n_cells, minlength=len(SectionKind))
        return {k.name: int(per[k]) for k in SectionKind}


_CACHE: "weakref.WeakKeyDictionary[RailGraph, Sections]" = weakref.WeakKeyDictionary()

#: A line is a passing place (``PARALLEL``) when another way between its two ends is at most this many times as
#: long as the line, plus :data:`PASSING_SLACK` cells: a double track, a loop, a parallel platform; not the long
#: way round the network.
PASSING_DETOUR = 1
PASSING_SLACK = 6


def sections(graph: RailGraph) -> Sections:
    """The :class:`Sections` of ``graph``'s map (built once per graph)."""
    out = _CACHE.get(graph)
    if out is None:
        out = _CACHE[graph] = _build(graph)
    return out


def _components(members: np.ndarray, links: list[list[int]]) -> np.ndarray:
    """Component id of each cell in ``members`` over ``links`` (neighbour lists), -1 elsewhere."""
    comp = np.full(len(members), -1, dtype=np.int64)
    n = 0
    for start in np.flatnonzero(members).tolist():
        if comp[start] >= 0:
            continue
        comp[start] = n
        stack = [start]
        while stack:
            c = stack.pop()
            for d in links[c]:
                if members[d] and comp[d] < 0:
                    comp[d] = n
                    stack.append(d)
        n += 1
    return comp


def _passable(i: int, ends: list[tuple[int, ...]], size: np.ndarray, dead: np.ndarray, at: dict[int, list[int]]) -> bool:
    """Whether line ``i`` has a short alternative between its two ends: another way, over other lines and
    junction cells, at most :data:`PASSING_DETOUR` times as long plus :data:`PASSING_SLACK` cells.

    :param at: per junction cluster, the two-ended lines that reach it.
    """
    if len(ends[i]) != 2 or dead[i]:
        return False
    a, b = ends[i]
    limit = PASSING_DETOUR * int(size[i]) + PASSING_SLACK
    # Dijkstra over junction clusters, the other two-ended lines as edges weighted by their cells (+1 per cluster).
    best = {a: 0}
    frontier = [(0, a)]
    while frontier:
        d, x = heapq.heappop(frontier)
        if x == b:
            return True
        if d > best.get(x, limit + 1):
            continue
        for j in at.get(x, ()):
            if j == i:
                continue
            y = ends[j][0] if ends[j][1] == x else ends[j][1]
            nd = d + int(size[j]) + 1
            if nd <= limit and nd < best.get(y, limit + 1):
                best[y] = nd
                heapq.heappush(frontier, (nd, y))
    return False


def _build(graph: RailGraph) -> Sections:
    h, w = graph.height, graph.width
    n_cells = h * w
    dirs = graph.exits.reshape(n_cells, 4, 4).any(axis=1)  # [n_cells, 4]: directions the cell's tracks lead to
    rail = dirs.any(axis=1)
    junction = graph.is_junction_cell & rail
    line = rail & ~junction
    links: list[list[int]] = [[] for _ in range(n_cells)]
    for c in np.flatnonzero(rail).tolist():
        r, col = divmod(c, w)
        for d in np.flatnonzero(dirs[c]).tolist():
            nr, nc = r + int(DIRECTION_OFFSETS[d, 0]), col + int(DIRECTION_OFFSETS[d, 1])
            if 0 <= nr < h and 0 <= nc < w and rail[nr * w + nc]:
                links[c].append(nr * w + nc)
    cluster = _components(junction, links)
    line_id = _components(line, links)
    n_lines = int(line_id.max()) + 1 if line.any() else 0

    ends: list[set[int]] = [set() for _ in range(n_lines)]
    dead = np.zeros(n_lines, dtype=bool)
    for c in np.flatnonzero(line).tolist():
        i = line_id[c]
        if dirs[c].sum() == 1:
            dead[i] = True
        for d in links[c]:
            if junction[d]:
                ends[i].add(int(cluster[d]))
    line_ends = [tuple(sorted(e)) for e in ends]
    size = np.bincount(line_id[line], minlength=n_lines)
    at: dict[int, list[int]] = {}  # cluster -> the two-ended lines at it
    for j, e in enumerate(line_ends):
        if len(e) == 2 and not dead[j]:
            for x in e:
                at.setdefault(x, []).append(j)
    line_kind = np.array([SectionKind.PARALLEL if _passable(i, line_ends, size, dead, at) else SectionKind.SINGLE
                          for i in range(n_lines)], dtype=np.int8)

    # Sections: the lines first, then one per junction cell.
    cell_section = np.full(n_cells, -1, dtype=np.int64)
    cell_section[line] = line_id[line]
    junction_cells = np.flatnonzero(junction)
    cell_section[junction_cells] = n_lines + np.arange(len(junction_cells))
    kind = np.concatenate([line_kind, np.full(len(junction_cells), SectionKind.JUNCTION, dtype=np.int8)])
    size = np.bincount(cell_section[rail], minlength=len(kind)).astype(np.int64)
    return Sections(
        cell_section=cell_section,
        kind=kind,
        n_cells=size,
        dead_end=np.concatenate([dead, np.zeros(len(junction_cells), dtype=bool)]),
        ends=tuple(line_ends) + ((),) * len(junction_cells),
        cluster=cluster,
    )
