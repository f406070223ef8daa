"""Minimum-communication policy (MCP, Ma, Kumar & Koenig, AAAI 2017): execute a plan robustly to delays.

The plan fixes, for every cell, the order in which trains visit it (by planned entry time). A train moves to
its next planned state only when

1. its plan says it may be there by then (it never runs ahead of its planned times, so dispatch times and
   planned waits are kept), and
2. the visit before its own in that cell's order is complete (that train has left the cell), or that train is
   in the cell now and moves out in the same step (Flatland allows following).

Under this rule delays (malfunctions) only delay: a conflict-free plan cannot deadlock. Sketch: the pending
move with the smallest planned time has every earlier visit of its cell completed or leaving at the same
planned time (that visit's exit was planned no later), so a chain of such moves ends at a free cell or closes
a cycle of trains moving together — a rotation, which Flatland allows (its motion check only stops swaps of
two trains, and two trains never wait on each other's cells in a conflict-free plan's orders).

:class:`MCPSchedule` holds the orders and each train's progress; :func:`project` simulates MCP ahead in time
(no further malfunctions) to re-time a plan after a breakdown.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

from sb3_flatland.planning.paths import TimedPath

_STAYS, _MOVES, _OPEN = 0, 1, 2


class DeadlockError(RuntimeError):
    """MCP found trains waiting on each other (only possible for a plan whose orders are inconsistent)."""


class MCPSchedule:
    """Per-cell visiting orders of a plan and each train's progress along its path.

    :param paths: one path per train (None: the train has no plan and takes part in no order).
    :param progress: index of the state each train stands in; -1 before it enters the map (default: -1 for
        paths that start off the map, 0 otherwise). ``len(path)`` means arrived.

    :ivar prev: ``prev[h][i]``: the visit ``(train, index)`` just before train ``h``'s visit ``i`` in that
        cell's order, or None if it is the first.
    """

    def __init__(self, paths: Sequence[Optional[TimedPath]], progress: Optional[Sequence[int]] = None) -> None:
        self.paths = list(paths)
        if progress is None:
            progress = [-1 if p is None or p.from_off_map else 0 for p in self.paths]
        self.progress = [int(k) for k in progress]
        by_cell: dict[int, list[tuple[int, int, int]]] = {}
        for h, p in enumerate(self.paths):
            if p is None:
                continue
            for i, (s, t) in enumerate(zip(p.states, p.times)):
                by_cell.setdefault(s >> 2, []).append((t, h, i))
        self.prev: list[Optional[list[Optional[tuple[int, int]]]]] = [
            None if p is None else [None] * len(p) for p in self.paths
        ]
        self.orders: dict[int, list[tuple[int, int]]] = {}
        for c, visits in by_cell.items():
            visits.sort()
            self.orders[c] = [(h, i) for _, h, i in visits]
            for (_, ha, ia), (_, hb, ib) in zip(visits, visits[1:]):
                self.prev[hb][ib] = (ha, ia)

    def copy(self) -> "MCPSchedule":
        """A schedule sharing the (immutable) paths and orders, with its own progress."""
        out = MCPSchedule.__new__(MCPSchedule)
        out.paths, out.prev, out.orders = self.paths, self.prev, self.orders
        out.progress = list(self.progress)
        return out

    def done(self, h: int) -> bool:
        """Whether train ``h`` has no move left (arrived, or has no plan)."""
        p = self.paths[h]
        return p is None or self.progress[h] >= len(p)

    def next_state(self, h: int) -> Optional[int]:
        """The state train ``h`` moves to next (None if it has none)."""
        p = self.paths[h]
        if p is None:
            return None
        k = self.progress[h] + 1
        return p.states[k] if k < len(p) else None

    def visit_complete(self, h: int, i: int) -> bool:
        """Whether train ``h`` has left the state of its visit ``i`` (or arrived)."""
        return self.progress[h] > i

    def moving(self, now: int, can_move: Callable[[int], bool]) -> list[int]:
        """Trains that move to their next planned state in the env step from ``now`` to ``now + 1``.

        :param can_move: whether a train is physically able to move in this step (not broken down; off the
            map: ready to depart).
        """
        memo: dict[int, int] = {}
        paths, progress, prev = self.paths, self.progress, self.prev

        def moves(h: int) -> bool:
            m = memo.get(h)
            if m is not None:
                return m != _STAYS  # _OPEN: h waits on itself through a cycle of followers -> they rotate together
            p = paths[h]
            k = progress[h] + 1
            if p is None or k >= len(p) or p.times[k] > now + 1 or not can_move(h):
                memo[h] = _STAYS
                return False
            before = prev[h][k]
            if before is None or progress[before[0]] > before[1]:
                memo[h] = _MOVES
                return True
            if progress[before[0]] < before[1]:
                memo[h] = _STAYS  # the train before has not even reached the cell
                return False
            memo[h] = _OPEN
            ok = moves(before[0])  # it is in the cell: follow it if it moves out now
            memo[h] = _MOVES if ok else _STAYS
            return ok

        return [h for h in range(len(paths)) if moves(h)]

    def next_event(self, now: int, free_at: Sequence[int]) -> Optional[int]:
        """Earliest step time after ``now`` at which some train's own timing lets it move (None: no train left)."""
        best = None
        for h, p in enumerate(self.paths):
            if p is None:
                continue
            k = self.progress[h] + 1
            if k >= len(p):
                continue
            t = max(p.times[k], free_at[h]) - 1
            if t > now and (best is None or t < best):
                best = t
        return best


def project(
    schedule: MCPSchedule,
    now: int,
    free_at: Sequence[int],
    steps_per_cell: Optional[Sequence[int]] = None,
    max_steps: int = 100_000,
) -> list[Optional[TimedPath]]:
    """The timed paths MCP execution follows from ``now`` if no further malfunction happens.

    The result is a conflict-free plan with the same cell orders, consistent with where the trains stand now,
    so it can replace the plan at any time (MCP then follows it without waiting).

    :param schedule: the current plan and progress (not modified).
    :param now: current timestep.
    :param free_at: ``free_at[h]``: earliest timestep train ``h`` can stand in its next cell (``now + r + 1``
        for a speed-1 train with ``r`` malfunction steps left, at most ``now + 1`` for one that can move).
    :param steps_per_cell: each train's shortest stay in a cell after the first move (all 1 if omitted).
    :return: per train the rest of its path from its current state (None for trains arrived or without a plan).
    :raises DeadlockError: if the orders are inconsistent (trains would wait on each other forever).
    """
    sched = schedule.copy()
    paths = sched.paths
    new_times: dict[int, list[int]] = {}
    for h, p in enumerate(paths):
        if p is None or sched.done(h):
            continue
        k = sched.progress[h]
        new_times[h] = [min(p.times[k], now)] if k >= 0 else []
    t = now
    remaining = sum(len(paths[h]) - 1 - sched.progress[h] for h in new_times)
    # Earliest time of each train's next move: free_at for the first one, then one cell's crossing time.
    ready_at = list(free_at)
    spc = steps_per_cell if steps_per_cell is not None else [1] * len(paths)
    for _ in range(max_steps):
        if remaining == 0:
            break
        movers = sched.moving(t, lambda h: t + 1 >= ready_at[h])
        if movers:
            for h in movers:
                sched.progress[h] += 1
                if sched.progress[h] == len(paths[h]) - 1:
                    sched.progress[h] += 1  # arrived: it leaves the map at once, as in Flatland
                new_times[h].append(t + 1)
                ready_at[h] = t + 1 + spc[h]
            remaining -= len(movers)
            t += 1
            continue
        nxt = sched.next_event(t, ready_at)
        if nxt is None:
            raise DeadlockError(f"MCP projection stuck at time {t}: trains wait on each other")
        t = nxt
    else:
        raise DeadlockError(f"MCP projection did not finish within {max_steps} steps")
    out: list[Optional[TimedPath]] = [None] * len(paths)
    for h, times in new_times.items():
        p = paths[h]
        k = schedule.progress[h]
        if k >= 0:
            out[h] = TimedPath(list(p.states[k:]), times, False)
        else:
            out[h] = TimedPath(list(p.states), times, p.from_off_map)
    return out
