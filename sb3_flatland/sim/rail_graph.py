"""The rail network as a directed graph over (cell, heading) states, built once per map.

A *state* is a train's ``((row, col), heading)``; its integer id is ``(row * width + col) * 4 + heading``.
Headings are Flatland's: 0 north, 1 east, 2 south, 3 west. A train in state ``s`` that leaves
its cell through exit direction ``e`` enters the neighbouring cell in direction ``e`` with heading ``e``.

Everything here depends only on the static rail, so one :class:`RailGraph` serves a whole episode
(and every snapshot/restore of it). Distance tables are cached per target set.
"""

from __future__ import annotations

from array import array
from typing import Iterable, Sequence

import numpy as np
from flatland.envs.rail_env_action import RailEnvActions

from sb3_flatland.sim.simple_paths import SimplePaths

#: Row/column offset of the neighbour in each direction (N, E, S, W).
DIRECTION_OFFSETS = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)
#: Distance value for "target unreachable".
UNREACHABLE = np.iinfo(np.int32).max
_NO_STATE = -1
_LEFT, _FORWARD, _RIGHT = RailEnvActions.MOVE_LEFT.value, RailEnvActions.MOVE_FORWARD.value, RailEnvActions.MOVE_RIGHT.value

State = tuple[tuple[int, int], int]


class DistanceTable:
    """Shortest-path distances (in cells) from every state to one target set, and the routes they imply.

    :ivar dist: int32 array ``[n_states]``, cells to the target (0 on a target state, ``UNREACHABLE`` if none).
    :ivar planned_next: int64 array ``[n_states]``, successor state on the shortest path (-1 if none).
    :ivar alt_next: int64 array ``[n_states]``, best successor through another exit that still reaches
        the target (-1 if the state has no such alternative).
    """

    __slots__ = ("dist", "planned_next", "alt_next", "targets")

    def __init__(self, dist: np.ndarray, planned_next: np.ndarray, alt_next: np.ndarray, targets: tuple[int, ...]):
        self.dist = dist
        self.planned_next = planned_next
        self.alt_next = alt_next
        self.targets = targets


class RailGraph:
    """Directed graph of a Flatland rail over (cell, heading) states.

    :param rail: the env's ``rail`` (a ``GridTransitionMap``).

    :ivar height, width: map size in cells.
    :ivar exits: bool array ``[n_states, 4]``, allowed exit directions of each state.
    :ivar successor: int64 array ``[n_states, 4]``, the state reached through each exit (-1 if none).
    :ivar exit_action: int8 array ``[n_states, 4]``, the Flatland action that takes each exit.
    :ivar n_exits: int8 array ``[n_states]``; ``is_decision`` is ``n_exits > 1``.
    :ivar is_junction_cell: bool array ``[height * width]``, the cell's tracks reach three or four of its
        neighbours: a switch (facing or trailing, depending on the heading) or a diamond crossing.
    :ivar single_next: int64 array ``[n_states]``, the successor of a single-exit state (-1 for the others).
    :ivar before_junction: bool array ``[n_states]``, a single-exit state whose next cell is a junction: where a
        signal protecting the junction would stand (holding a train there blocks no other route).
    """

    def __init__(self, rail) -> None:
        self.height, self.width = int(rail.height), int(rail.width)
        n_states = self.height * self.width * 4
        self.n_states = n_states
        # Flatland's own decoding (rail.get_transitions is transitions.get_transitions of the cell's code), asked once
        # per distinct cell code: a map has a few dozen of them among thousands of cells.
        codes, cell_code = np.unique(np.asarray(rail.grid, dtype=np.int64).reshape(-1), return_inverse=True)
        by_code = np.array(
            [[rail.transitions.get_transitions(int(v), d) for d in range(4)] for v in codes.tolist()], dtype=bool
        ).reshape(len(codes), 4, 4)
        exits = by_code[cell_code.reshape(-1)].reshape(n_states, 4)
        self.exits = exits
        self.n_exits = exits.sum(axis=1).astype(np.int8)
        self.is_decision = self.n_exits > 1
        self.valid = self.n_exits > 0

        states = np.arange(n_states)
        cells = states // 4
        rows, cols = cells // self.width, cells % self.width
        successor = np.full((n_states, 4), _NO_STATE, dtype=np.int64)
        for e in range(4):
            nr, nc = rows + DIRECTION_OFFSETS[e, 0], cols + DIRECTION_OFFSETS[e, 1]
            inside = (nr >= 0) & (nr < self.height) & (nc >= 0) & (nc < self.width) & exits[:, e]
            successor[inside, e] = (nr[inside] * self.width + nc[inside]) * 4 + e
        self.successor = successor

        # Flatland's action for each exit: a single exit is always MOVE_FORWARD (Flatland follows the
        # only transition, including dead-end reversals); otherwise the relative turn.
        heading = states % 4
        action = np.full((n_states, 4), -1, dtype=np.int8)
        for e in range(4):
            rel = (e - heading) % 4
            a = np.full(n_states, _FORWARD, dtype=np.int8)
            a[rel == 3] = _LEFT
            a[rel == 1] = _RIGHT
            action[exits[:, e], e] = a[exits[:, e]]
        single = self.n_exits == 1
        action[single] = np.where(exits[single], _FORWARD, -1)
        self.exit_action = action

        cell_dirs = exits.reshape(-1, 4, 4).any(axis=1)  # [n_cells, 4]: directions the cell's tracks lead to
        self.is_junction_cell = cell_dirs.sum(axis=1) >= 3
        self.single_next = np.where(self.n_exits == 1, successor.max(axis=1), _NO_STATE)
        self.before_junction = (self.single_next >= 0) & self.is_junction_cell[np.maximum(self.single_next, 0) // 4]

        # Exit preference for tie-breaks between equally short routes: straight, left, right, back.
        self._exit_order = np.stack([(heading + k) % 4 for k in (0, 3, 1, 2)], axis=1)
        self._preds: list[list[int]] | None = None
        self._tables: dict[tuple[int, ...], DistanceTable] = {}
        self._yen: SimplePaths | None = None
        self._kpaths: dict[tuple[int, tuple[int, ...], int], list[list[int]]] = {}
        self._paths: dict[tuple[int, tuple[int, ...]], list[int]] = {}
        self._next_lists: dict[tuple[int, ...], list[int]] = {}
        self._dist_lists: dict[tuple[int, ...], list[int]] = {}

    # ------------------------------------------------------------------ ids
    def state_id(self, state: State) -> int:
        """Integer id of ``((row, col), heading)``."""
        (r, c), d = state
        return (int(r) * self.width + int(c)) * 4 + int(d)

    def state_of(self, sid: int) -> State:
        """``((row, col), heading)`` of a state id."""
        cell, d = divmod(int(sid), 4)
        return (divmod(cell, self.width), d)

    def cell_of(self, sid: int) -> int:
        """Flat cell index ``row * width + col`` of a state id."""
        return int(sid) // 4

    # ------------------------------------------------------------ distances
    def target_key(self, targets: Iterable[State]) -> tuple[int, ...]:
        """Canonical key of a set of target states."""
        return tuple(sorted(self.state_id(t) for t in targets))

    def table(self, targets: Iterable[State] | tuple[int, ...]) -> DistanceTable:
        """Distance table to ``targets`` (state tuples or a key from :meth:`target_key`), cached."""
        key = targets if isinstance(targets, tuple) and all(isinstance(t, (int, np.integer)) for t in targets) else self.target_key(targets)
        return self.tables([key])[0]

    def tables(self, keys: Sequence[tuple[int, ...]]) -> list[DistanceTable]:
        """Distance tables to several target keys (from :meth:`target_key`), cached; the missing ones built in one
        batch (a simulator needs one per distinct target at construction)."""
        missing = [k for k in dict.fromkeys(keys) if k not in self._tables]
        if missing:
            self._tables.update(zip(missing, self._build_tables(missing)))
        return [self._tables[k] for k in keys]

    def _predecessors(self) -> list[list[int]]:
        if self._preds is None:
            preds: list[list[int]] = [[] for _ in range(self.n_states)]
            src, _ = np.nonzero(self.successor >= 0)
            dst = self.successor[self.successor >= 0]
            for s, t in zip(src.tolist(), dst.tolist()):
                preds[t].append(s)
            self._preds = preds
        return self._preds

    def _distances(self, key: tuple[int, ...]) -> np.ndarray:
        """int64 ``[n_states]``: cells from every state to the nearest state of ``key`` (``UNREACHABLE`` if none),
        breadth-first over the predecessors, one level at a time (into an ``array`` that numpy then reads in place)."""
        preds = self._predecessors()
        dist = array("q", [UNREACHABLE]) * self.n_states
        for t in key:
            dist[t] = 0
        frontier, d = list(key), 0
        while frontier:
            d += 1
            reached = []
            for s in frontier:
                for p in preds[s]:
                    if dist[p] == UNREACHABLE:
                        dist[p] = d
                        reached.append(p)
            frontier = reached
        return np.frombuffer(dist, dtype=np.int64)

    def _build_tables(self, keys: Sequence[tuple[int, ...]]) -> list[DistanceTable]:
        n_states, n_keys = self.n_states, len(keys)
        dist = np.stack([self._distances(key) for key in keys])  # [n_keys, n_states]
        planned = np.full((n_keys, n_states), _NO_STATE, dtype=np.int64)
        alt = np.full((n_keys, n_states), _NO_STATE, dtype=np.int64)
        # A state with one exit follows it (if the target is reached through it) and has no alternative.
        single = np.flatnonzero(self.n_exits == 1)
        nxt = self.successor[single].max(axis=1)
        through = np.where(nxt >= 0, dist[:, np.maximum(nxt, 0)], UNREACHABLE)
        planned[:, single] = np.where(through < UNREACHABLE, nxt, _NO_STATE)
        # The others: distance through each exit, in preference order; argmin picks the first of equals.
        multi = np.flatnonzero(self.n_exits > 1)
        succ = np.take_along_axis(self.successor[multi], self._exit_order[multi], axis=1)  # [n_multi, 4]
        through = np.where(succ >= 0, dist[:, np.maximum(succ, 0)], UNREACHABLE)  # [n_keys, n_multi, 4]
        for out in (planned, alt):
            best = np.argmin(through, axis=2)[..., None]
            out[:, multi] = np.where(np.take_along_axis(through, best, axis=2) < UNREACHABLE,
                                     np.take_along_axis(succ[None], best, axis=2), _NO_STATE)[..., 0]
            np.put_along_axis(through, best, UNREACHABLE, axis=2)  # the alternative is the best of the other exits
        tables = []
        for i, key in enumerate(keys):
            planned[i, list(key)] = _NO_STATE  # a train on its target has arrived
            alt[i, planned[i] < 0] = _NO_STATE
            tables.append(DistanceTable(dist[i].astype(np.int32), planned[i].copy(), alt[i].copy(), key))
        return tables

    # ---------------------------------------------------------------- paths
    def follow(self, start: int, table: DistanceTable, max_len: int | None = None) -> list[int]:
        """States of the planned path from ``start`` to the target (both included).

        Whole paths are cached per (start, target): observations ask for every active train's path at every
        timestep, and the rail is static.
        """
        key = (int(start), table.targets)
        path = self._paths.get(key)
        if path is None:
            path = [int(start)]
            nxt = self._next_lists.get(table.targets)
            if nxt is None:
                nxt = self._next_lists[table.targets] = table.planned_next.tolist()
            s = int(start)
            while len(path) < self.n_states:
                s = nxt[s]
                if s < 0:
                    break
                path.append(s)
            self._paths[key] = path
        return list(path if max_len is None else path[:max_len])

    def k_shortest_paths(self, start: int, key: tuple[int, ...], k: int) -> list[list[int]]:
        """Up to ``k`` loop-free shortest state paths from ``start`` to the target set ``key``, shortest first.

        Cached per (start, target, k): the rail is static within an episode.
        """
        cache_key = (int(start), key, int(k))
        paths = self._kpaths.get(cache_key)
        if paths is None:
            paths = []
            if self.table(key).dist[start] < UNREACHABLE:
                paths = self._simple_paths().shortest_simple_paths(int(start), key, k, self._dist_list(key))
            self._kpaths[cache_key] = paths
        return paths

    def _dist_list(self, key: tuple[int, ...]) -> list[int]:
        dist = self._dist_lists.get(key)
        if dist is None:
            dist = self._dist_lists[key] = self.table(key).dist.tolist()
        return dist

    def _simple_paths(self) -> SimplePaths:
        if self._yen is None:
            # Successors by exit, as networkx held them when built from this array's edges in row-major order.
            self._yen = SimplePaths([row[row >= 0].tolist() for row in self.successor])
        return self._yen

    def cells(self, path: Sequence[int]) -> np.ndarray:
        """Flat cell indices (int64) of a state path."""
        return np.asarray(path, dtype=np.int64) // 4
