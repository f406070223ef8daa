"""The shield's rule in the planner: plans whose every move the shield admits, by the shield's own definitions.

The shield (:mod:`sb3_flatland.sim.shield`) masks a move of a train when another train is committed to a run of
track along which their routes oppose and the mover's stretch enters that run. It knows nothing of timing: a plan
that times a train into a single track just after an oncoming train will have turned off it is still masked while
that train is committed there, and the repair re-times the move, again and again. So the planner checks every
path it finds against the shield's rule on the plan's own timeline, with the shield's :class:`Track`,
:class:`Route` and :func:`head_on` (one definition of a run, not two), and constrains the search where the rule
would mask a move:

- a move of this train (a dispatch, or leaving a hold) at decision step ``d`` while a planned train is committed
  against it: the cell the move enters is blocked for this train until that commitment changes;
- a planned train's move at step ``d`` that this train's commitment would mask: this train's move that started the
  commitment is blocked until after ``d`` (it lets the other train go first, then meets the first case).

The blocks are reservations of a stand-in train, added for this search only; the search is repeated until the path
is admissible or :data:`MAX_TRIES` is spent (then the last path is kept: a move masked in execution is re-timed by
the repair, as before). Timeline of a path (``states[k]`` entered at ``times[k]``): a train stands in
``states[k]`` during ``[times[k], times[k + 1])``; its move out of a hold ``k`` is decided at
``times[k + 1] - steps_per_cell``; a dispatch at ``times[0] - 1``; from its arrival on it is off the map. Committed
(the shield's words): standing at a hold and not moving, to the edge it faces; otherwise to its stretch.
"""

from __future__ import annotations

import bisect
from typing import Optional, Sequence

from sb3_flatland.planning.paths import TimedPath
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.sim.shield import Route, Track, head_on

#: Searches of one train before its last path is kept as it is.
MAX_TRIES = 12
#: Stand-in train ids of the blocks (one per planned train: ``BLOCKER_BASE - train``), below every real train.
BLOCKER_BASE = -(1 << 20)


class PlanTimeline:
    """One planned path as the shield sees it over time (tracks cached per path object).

    :param path: the timed path.
    :param holds: ``holds[s]``: state ``s`` is a hold (a state of the decision set).
    :param n_cells: cells of the map.
    :param steps_per_cell: the train's timesteps per cell.
    """

    __slots__ = ("path", "track", "times", "holds", "step", "moves")

    def __init__(self, path: TimedPath, holds: Sequence[bool], n_cells: int, steps_per_cell: int = 1) -> None:
        self.path = path
        self.times = path.times
        self.holds = [bool(holds[s]) for s in path.states]
        self.track = Track([s >> 2 for s in path.states], self.holds, n_cells)
        self.step = int(steps_per_cell)
        #: (decision step, index of the state moved from; -1 for a dispatch) of every move the shield is asked about.
        self.moves: list[tuple[int, int]] = []
        if path.from_off_map:
            self.moves.append((self.times[0] - 1, -1))
        for k in range(len(path.states) - 1):
            if self.holds[k]:
                self.moves.append((self.times[k + 1] - self.step, k))

    def index_at(self, t: int) -> Optional[int]:
        """The index of the state the train stands in at step ``t`` (None: off the map, before or after)."""
        times = self.times
        if t < times[0] or t >= times[-1]:
            return None
        return bisect.bisect_right(times, t) - 1

    def route(self, k: int) -> Route:
        return self.track.route(k)

    def moving_route(self, k: int) -> Route:
        """The route a move from index ``k`` (-1: a dispatch, from the start state) asks about."""
        return self.track.route(max(k, 0))

    def commitment(self, t: int) -> Optional[tuple[Route, int, int]]:
        """``(route, edges committed, step at which that changes)`` at step ``t``, None when off the map.

        At the step of its own move a train counts as committed to its stretch: two trains asking for opposing
        track in one step are never both planned to get it."""
        k = self.index_at(t)
        if k is None:
            return None
        r = self.track.route(k)
        until = self.times[k + 1]
        if self.holds[k] and t < self.times[k + 1] - self.step:
            return r, len(r.standing), self.times[k + 1] - self.step
        return r, len(r.stretch), until


class ShieldRule:
    """Checks and constrains the searches of one planning problem by the rule of one simulator's shield.

    :param shield: the simulator's :class:`~sb3_flatland.sim.shield.Shield` (its holds, routes and deviations).

    What it does not model: the shield also counts a move it *allows* a train it serves first in a timestep (both
    options of a decision point) as that train's commitment, before anyone answers, so a train the plan keeps
    waiting at a hold can still mask another's move for a step. Modelled as the shield serves (the first step a
    train asks at a hold, in the shield's order), those claims cost level 4 seed 0 half its arrivals (0.39 against
    0.69): most waiting trains are themselves masked and claim nothing, which the plan cannot see.
    """

    def __init__(self, shield) -> None:
        sim = shield.sim
        self.shield = shield
        self.holds = list(shield._is_hold)
        self.n_cells = int(shield.n_cells)
        self.steps_per_cell = sim.steps_per_cell.tolist()

        self._timelines: dict[int, PlanTimeline] = {}  # id(path) -> its timeline, with the path kept alive
        #: Searches repeated, paths admitted after constraints, paths kept with a masked move.
        self.stats = {"repeated_searches": 0, "constrained": 0, "kept_masked": 0}

    def timeline(self, h: int, path: TimedPath) -> PlanTimeline:
        tl = self._timelines.get(id(path))
        if tl is None or tl.path is not path:
            if len(self._timelines) > 1 << 14:
                self._timelines.clear()
            tl = self._timelines[id(path)] = PlanTimeline(path, self.holds, self.n_cells, self.steps_per_cell[h])
        return tl

    def _neighbours(self, h: int, path: TimedPath, res: ReservationTable) -> list[tuple[int, PlanTimeline]]:
        """The planned trains whose paths share a cell with ``path`` (only those can oppose it)."""
        seen: set[int] = set()
        for s in path.states:
            for _, _, b, _ in res.reservations(s >> 2):
                seen.add(b)
        seen.discard(h)
        out = []
        for b in sorted(seen):
            p = res.path_of(b)
            if p is not None:
                out.append((b, self.timeline(b, p)))
        return out

    def first_violation(self, h: int, path: TimedPath, res: ReservationTable) -> Optional[tuple[int, int, int]]:
        """The first move the shield would mask, as a block for this train: ``(cell, from step, to step)``, or None.

        :param res: the reservations of the planned trains, with their paths (:meth:`ReservationTable.path_of`).
        """
        mine = self.timeline(h, path)
        others = self._neighbours(h, path, res)
        if not others:
            return None
        cells = [s >> 2 for s in path.states]
        found: Optional[tuple[int, int, int]] = None
        # This train's moves against the others' commitments.
        for d, k in mine.moves:
            r = mine.moving_route(k)
            n = len(r.stretch)
            for _, tl in others:
                c = tl.commitment(d)
                if c is not None and head_on(r, n, c[0], c[1]):
                    found = (cells[k + 1], d + 1, max(c[2], d + 1) + 1)
                    break
            if found is not None:
                break
        # The others' moves against this train's commitments.
        for _, tl in others:
            for d, k in tl.moves:
                c = mine.commitment(d)
                if c is None:
                    continue
                r = tl.moving_route(k)
                if head_on(r, len(r.stretch), c[0], c[1]):
                    started = _move_before(mine, d)
                    if started is None:
                        continue  # committed from the plan's start (it stands where it must): nothing to re-time
                    d0, k0 = started
                    block = (cells[k0 + 1], d0 + 1, d + 2)
                    if found is None or block[1] < found[1]:
                        found = block
                    break
        return found

    def search(self, h: int, search_fn, path: Optional[TimedPath], res: ReservationTable) -> Optional[TimedPath]:
        """``path`` (found by ``search_fn()`` around ``res``), searched again under blocks until the shield admits
        every move of it or :data:`MAX_TRIES` searches are spent.

        :param search_fn: the train's search around ``res`` (called again with the blocks added to ``res``).
        """
        if path is None:
            return None
        blocker = BLOCKER_BASE - h
        tries = 0
        try:
            while tries < MAX_TRIES:
                block = self.first_violation(h, path, res)
                if block is None:
                    if tries:
                        self.stats["constrained"] += 1
                    return path
                cell, lo, hi = block
                res.add(blocker, cell, lo, hi)
                tries += 1
                self.stats["repeated_searches"] += 1
                again = search_fn()
                if again is None:
                    break
                path = again
            self.stats["kept_masked"] += 1
            return path
        finally:
            res.remove(blocker)


def _move_before(tl: PlanTimeline, t: int) -> Optional[tuple[int, int]]:
    """The last move of ``tl`` decided at or before step ``t`` (None if none)."""
    best = None
    for d, k in tl.moves:
        if d <= t:
            best = (d, k)
    return best
