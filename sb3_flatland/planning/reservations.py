"""Reservation table: which train holds which cell when, and the safe intervals left for the next train.

Semantics (Flatland 4.3, speed 1; see :mod:`sb3_flatland.planning.paths` for the time convention): a train
*holds* a cell during ``[t_in, t_out)``, from the timestep it stands there first to the timestep it stands in
the next cell (its target cell until ``arrival + 1``). Another train may stand there from ``t_out`` on —
Flatland lets a train enter a cell in the step its occupant leaves it (following) — and must have left by
the holder's ``t_in``. Following is not allowed head-on: a train may not enter cell ``c'`` from ``c`` in the step
the holder of ``c'`` enters ``c`` (a swap), so each reservation remembers the cell its holder came from.
"""

from __future__ import annotations

import bisect
from typing import Iterable, Optional

from sb3_flatland.planning.paths import INF_TIME, TimedPath

#: One reservation: ``(t_in, t_out, train, from_cell)``; ``from_cell`` -1 when entered from off the map.
Reservation = tuple[int, int, int, int]
#: One safe interval of a cell: ``(lo, hi, next_from)``. A train may hold the cell during ``[t_in, t_out)``
#: with ``lo <= t_in`` and ``t_out <= hi``; ``next_from`` is the cell the train that takes the cell at ``hi``
#: comes from (-2 if none): leaving into that cell exactly at ``hi`` would be a swap.
SafeInterval = tuple[int, int, int]


class ReservationTable:
    """Per-cell sorted reservations of a set of trains, with cached safe intervals.

    Reservations of different trains must not overlap (the planners only add conflict-free paths);
    :meth:`add_path` does not check it, :func:`~sb3_flatland.planning.paths.find_conflicts` does.
    """

    def __init__(self) -> None:
        self._cells: dict[int, list[Reservation]] = {}
        self._by_train: dict[int, list[tuple[int, Reservation]]] = {}
        self._safe: dict[int, list[SafeInterval]] = {}
        self._paths: dict[int, TimedPath] = {}  # train -> the path it reserved (what the shield's rule reads)

    def __contains__(self, train: int) -> bool:
        return train in self._by_train

    @property
    def trains(self) -> list[int]:
        """Trains holding at least one reservation."""
        return list(self._by_train)

    def reservations(self, cell: int) -> list[Reservation]:
        """Reservations of ``cell``, sorted by entry time."""
        return list(self._cells.get(cell, ()))

    def add(self, train: int, cell: int, t_in: int, t_out: int = INF_TIME, from_cell: int = -1) -> None:
        """Reserve ``cell`` for ``train`` during ``[t_in, t_out)`` (default: from ``t_in`` forever)."""
        r = (int(t_in), int(t_out), int(train), int(from_cell))
        bisect.insort(self._cells.setdefault(cell, []), r)
        self._by_train.setdefault(train, []).append((cell, r))
        self._safe.pop(cell, None)

    def add_path(self, train: int, path: TimedPath) -> None:
        """Reserve every visit of ``path`` (see :meth:`TimedPath.occupancy`)."""
        for c, t_in, t_out, frm in path.occupancy():
            self.add(train, c, t_in, t_out, frm)
        self._paths[int(train)] = path

    def path_of(self, train: int) -> Optional[TimedPath]:
        """The path ``train`` reserved by :meth:`add_path` (None: none, or only single cells)."""
        return self._paths.get(int(train))

    def add_paths(self, paths: Iterable[tuple[int, Optional[TimedPath]]]) -> None:
        """Reserve ``(train, path)`` pairs; None paths are skipped."""
        for h, p in paths:
            if p is not None:
                self.add_path(h, p)

    def remove(self, train: int) -> None:
        """Drop every reservation of ``train`` (no-op if it has none)."""
        self._paths.pop(int(train), None)
        for cell, r in self._by_train.pop(train, ()):
            lst = self._cells[cell]
            lst.pop(bisect.bisect_left(lst, r))
            self._safe.pop(cell, None)

    def safe_intervals(self, cell: int) -> list[SafeInterval]:
        """Maximal intervals in which ``cell`` is free, sorted (``[(0, INF_TIME, -2)]`` for an unreserved cell)."""
        safe = self._safe.get(cell)
        if safe is None:
            safe = []
            lo = 0
            for t_in, t_out, _, frm in self._cells.get(cell, ()):
                if t_in > lo:
                    safe.append((lo, t_in, frm))
                if t_out > lo:
                    lo = t_out
            if lo < INF_TIME:
                safe.append((lo, INF_TIME, -2))
            self._safe[cell] = safe
        return safe

    def interval_at(self, cell: int, t: int) -> Optional[SafeInterval]:
        """The safe interval of ``cell`` containing timestep ``t`` (None if ``t`` is reserved)."""
        safe = self.safe_intervals(cell)
        i = bisect.bisect_right(safe, (t, INF_TIME + 1, 0)) - 1
        if i >= 0 and safe[i][0] <= t < safe[i][1]:
            return safe[i]
        return None

    def queue_end(self, cell: int, t: int, from_cell: int) -> Optional[int]:
        """When ``cell`` becomes free for a train queued in ``from_cell`` behind the trains holding it at ``t``.

        Returns the end of the unbroken run of reservations of ``cell`` that covers timestep ``t``, provided every
        reservation of the run was entered from ``from_cell`` (the trains ahead on the same track, which Flatland
        does not let a follower pass); None if ``cell`` is free at ``t`` or another train holds it then.
        """
        lst = self._cells.get(cell)
        if not lst:
            return None
        i = bisect.bisect_right(lst, (t, INF_TIME + 1, 0, 0)) - 1
        if i < 0 or lst[i][1] <= t:
            return None
        end = None
        for t_in, t_out, _, frm in lst[i:]:
            if end is not None and t_in > end:
                break
            if frm != from_cell:
                return None
            end = t_out
        return end if end is not None and end < INF_TIME else None

    def copy(self) -> "ReservationTable":
        """An independent table with the same reservations."""
        out = ReservationTable()
        out._cells = {c: list(v) for c, v in self._cells.items()}
        out._by_train = {h: list(v) for h, v in self._by_train.items()}
        out._paths = dict(self._paths)
        return out
