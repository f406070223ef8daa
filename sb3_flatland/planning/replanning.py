"""Replanning during execution: after a malfunction (partial) and after the plan lost track of the trains (full).

**Partial replanning** (:func:`replan_after_malfunction`). When trains break down, MCP alone keeps the plan's
cell orders, so every train ordered behind a broken one waits for it — one breakdown can stall a whole
corridor. Instead:

1. project the plan ahead with the broken trains' known down time (:func:`~sb3_flatland.planning.mcp.project`):
   a conflict-free plan from the current state with the old orders (the status quo); trains off the map whose
   projected arrival is after T_max are cancelled there (dispatching them can only block others);
2. the *affected* trains are those the breakdown delays in that projection (directly or through others);
3. each affected train in turn (those on the map first, then by priority) drops its path and is searched
   again by SIPP around everyone else's current paths — including the broken trains' updated occupancy —
   with T_max as deadline off the map and none on the map; the new path is kept if it arrives earlier.
   Its old path is always still feasible (the others were planned around it), so no train gets worse and
   the plan stays conflict-free and consistent with the trains' current states after every step; a second
   pass uses room freed by the first;
4. the trains cancelled in step 1 are searched last, in whatever room is left.

So MCP stays deadlock-free whatever the outcome, and the plan is never worse than the projection.

**Full replanning** (:func:`replan_from_state`) is the fallback when the trains no longer follow the plan and
the repair of :mod:`sb3_flatland.planning.repair` cannot fit them back in (or is turned off): every
train is planned from where it stands, on-map trains first (failed ones moved to the front and the round
repeated); a train on the map for which no path exists (e.g. deadlocked) keeps its cell forever and the others
plan around it. With the problem's :class:`~sb3_flatland.planning.problem.Rescheduling` (the rescheduler) the trains
on the map are planned leaders first and a train without a path holds its cell only for a while against them
(:func:`plan_on_map`).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

from sb3_flatland.planning.lns import route_from
from sb3_flatland.planning.paths import INF_TIME, TimedPath, find_conflicts, plan_score
from sb3_flatland.planning.prioritised import off_map_start
from sb3_flatland.planning.problem import PlanningProblem
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.planning.sipp import MAX_EXPANSIONS, Start


@dataclass
class ReplanResult:
    """Outcome of a replanning.

    :ivar paths: the plan to follow from now on (per train; None: arrived, cancelled or without a path).
    :ivar affected: trains whose paths were dropped and searched again.
    :ivar accepted: the replanned paths were kept (False: the MCP projection was kept).
    :ivar parked: trains on the map left without a path (full replanning only); they hold their cell forever.
    """

    paths: list[Optional[TimedPath]]
    affected: list[int] = field(default_factory=list)
    accepted: bool = False
    parked: list[int] = field(default_factory=list)
    planning_time_s: float = 0.0


def replan_after_malfunction(
    problem: PlanningProblem,
    projected: Sequence[Optional[TimedPath]],
    planned_arrival: Sequence[Optional[int]],
    on_map: Sequence[bool],
    broken: Sequence[int],
    free_at: Sequence[int],
    rank: Sequence[int],
    now: int,
    parked: Sequence[tuple[int, int]] = (),
    max_expansions: int = MAX_EXPANSIONS,
    max_passes: int = 2,
) -> ReplanResult:
    """Partial replanning after new breakdowns (see the module docstring).

    :param projected: MCP projection of the current plan from ``now`` with the breakdowns (per train).
    :param planned_arrival: arrival of each train in the plan before the breakdowns (None: no plan).
    :param on_map: whether each train stands on the map now.
    :param broken: the trains that broke down (they keep their route and projected timing).
    :param free_at: earliest timestep each train can stand in its next cell (0: no constraint).
    :param rank: priority of each train (smaller is planned first).
    :param now: current timestep.
    :param parked: ``(train, cell)`` of trains on the map without a path: they hold their cell forever.
    :param max_passes: passes over the affected trains (a later pass can use room freed by the first).
    """
    t0 = time.perf_counter()
    deadline = problem.deadline
    paths = list(projected)
    late: list[int] = []
    for h, p in enumerate(paths):
        if p is not None and not on_map[h] and p.arrival > deadline:
            paths[h] = None  # would arrive too late anyway: cancel rather than block the map
            late.append(h)
    broken_set = set(int(h) for h in broken)
    affected = sorted(
        (h for h, p in enumerate(paths)
         if p is not None and h not in broken_set and planned_arrival[h] is not None and p.arrival > planned_arrival[h]),
        key=lambda x: (not on_map[x], rank[x]),
    )
    result = ReplanResult(paths, affected + late)
    res = ReservationTable()
    res.add_paths(enumerate(paths))
    for h, c in parked:
        res.add(h, c, now)

    def search(h: int) -> Optional[TimedPath]:
        if on_map[h]:
            start, dl = Start(paths[h].states[0], now, on_map=True, first_move=max(now + 1, free_at[h])), INF_TIME
        else:
            s = off_map_start(problem, h, now)
            start, dl = Start(s.state, max(s.time, free_at[h])), deadline
        return problem.search(h, start, res, dl, max_expansions)

    # Each affected train in turn is searched again around all the others. Its current path is still feasible
    # (everyone else was planned around it), so SIPP's earliest arrival is never later: the plan stays
    # conflict-free and consistent with the current state after every step, and only improves.
    for _ in range(max_passes):
        improved = False
        for h in affected:
            old = paths[h]
            res.remove(h)
            new = search(h)
            if new is not None and new.arrival < old.arrival:
                paths[h] = new
                improved = True
            res.add_path(h, paths[h])
        if not improved:
            break
    # Trains cancelled above get a chance in whatever room is left.
    for h in sorted(late, key=lambda x: rank[x]):
        new = search(h)
        if new is not None:
            paths[h] = new
            res.add_path(h, new)
    result.accepted = plan_score(paths, deadline) < plan_score(projected, deadline)
    result.planning_time_s = time.perf_counter() - t0
    return result


def search_on_map(problem: PlanningProblem, h: int, state: int, now: int, free_at: int, res: ReservationTable,
                   max_expansions: int) -> Optional[TimedPath]:
    start = Start(int(state), now, on_map=True, first_move=max(now + 1, free_at))
    path = problem.search(h, start, res, INF_TIME, max_expansions)
    if path is None and problem.can_wait is not None:
        # Stops restricted to decision points: a train that must wait elsewhere (behind a broken train, say) is
        # planned with stops anywhere as a last resort; Flatland holds it there anyway while the cell ahead is taken.
        path = problem.search(h, start, res, INF_TIME, max_expansions, wait_anywhere=True)
    return path


def plan_on_map(
    problem: PlanningProblem, trains: Sequence[int], current: Sequence[int], free_at: Sequence[int], now: int,
    max_expansions: int, rounds: int = 4, base: Optional[ReservationTable] = None,
) -> tuple[ReservationTable, dict[int, TimedPath], list[int]]:
    """Plan the trains standing on the map (they cannot be cancelled); return the table, paths and trains left.

    ``base`` (not modified): reservations of trains that keep their paths; the trains are planned around them
    (the consistency check below covers only the trains planned here: a caller with a ``base`` checks that no
    kept path crosses the cell of a train left without a path).

    Each train not yet planned holds only its current cell at ``now``, so the trains planned first may follow
    it out. A train whose search fails then holds its cell forever; that is consistent only if no train planned
    before it crosses that cell, so otherwise the round is repeated with the failed trains first. After
    ``rounds`` rounds the fallback holds every unplanned train's cell forever and retries the failed trains until a
    pass plans nobody new (always consistent, but trains queued behind an unplanned one may be left too).

    With ``problem.rescheduling`` (:class:`~sb3_flatland.planning.problem.Rescheduling`) the rescheduler's way instead
    (:func:`_plan_on_map_rescheduling`).
    """
    if problem.rescheduling is not None:
        return _plan_on_map_rescheduling(problem, trains, current, free_at, now, max_expansions, rounds, base)
    order = list(trains)

    def fresh() -> ReservationTable:
        return base.copy() if base is not None else ReservationTable()

    for _ in range(rounds):
        res, planned, failed = _plan_round(problem, order, current, free_at, now, max_expansions, base, INF_TIME)
        if not failed:
            return res, planned, []
        blocked = [(current[h] >> 2, now, INF_TIME) for h in failed]
        if not find_conflicts(list(planned.values()), blocked):
            return res, planned, failed
        order = failed + [h for h in order if h not in failed]
    res = fresh()
    waiting = list(trains)
    for h in waiting:
        res.add(h, current[h] >> 2, now)
    planned = {}
    progress = True
    while waiting and progress:
        progress = False
        still = []
        for h in waiting:
            res.remove(h)
            path = search_on_map(problem, h, current[h], now, free_at[h], res, max_expansions)
            if path is None:
                res.add(h, current[h] >> 2, now)
                still.append(h)
            else:
                res.add_path(h, path)
                planned[h] = path
                progress = True
        waiting = still
    return res, planned, waiting


def leaders_first(problem: PlanningProblem, trains: Sequence[int], current: Sequence[int]) -> list[int]:
    """``trains`` (standing on the map) ordered so that a train standing on another's shortest route ahead comes
    before it; otherwise in the given order (a cycle of trains each ahead of the next, on a loop, is broken at the
    first of them in the given order).

    :param current: state each train stands in (all of ``trains`` on the map).
    """
    trains = [int(h) for h in trains]
    position = {h: i for i, h in enumerate(trains)}
    standing: dict[int, list[int]] = {}
    for h in trains:
        standing.setdefault(current[h] >> 2, []).append(h)
    behind: dict[int, set[int]] = {h: set() for h in trains}  # leader -> the trains it stands ahead of
    ahead = dict.fromkeys(trains, 0)  # train -> how many of the others stand on its route ahead
    for h in trains:
        for s in route_from(problem, h, current[h])[1:]:
            for g in standing.get(s >> 2, ()):
                if g != h and h not in behind[g]:
                    behind[g].add(h)
                    ahead[h] += 1
    ready = [(position[h], h) for h in trains if ahead[h] == 0]
    heapq.heapify(ready)
    out: list[int] = []
    done: set[int] = set()
    while len(out) < len(trains):
        if not ready:
            h = next(x for x in trains if x not in done)
            ready.append((position[h], h))
        _, h = heapq.heappop(ready)
        if h in done:
            continue
        done.add(h)
        out.append(h)
        for g in behind[h]:
            ahead[g] -= 1
            if ahead[g] == 0 and g not in done:
                heapq.heappush(ready, (position[g], g))
    return out


def _holds_during(path: TimedPath, cells: set[int], start: int, end: int) -> bool:
    """Whether ``path`` stands in one of ``cells`` at some time in ``[start, end)``."""
    return any(c in cells and t_out > start and t_in < end for c, t_in, t_out, _ in path.occupancy())


def _plan_round(
    problem: PlanningProblem, order: Sequence[int], current: Sequence[int], free_at: Sequence[int], now: int,
    max_expansions: int, base: Optional[ReservationTable], until: int,
    kept: Optional[dict[int, TimedPath]] = None, held: Sequence[int] = (),
) -> tuple[ReservationTable, dict[int, TimedPath], list[int]]:
    """One pass of :func:`plan_on_map`: ``order``'s trains searched in turn around ``base`` (not modified), the
    ``kept`` paths and the cells of the ``held`` trains (until ``until``); a train not searched yet holds its cell at
    ``now``, one without a path until ``until`` (INF_TIME: for ever, the planner before the rescheduler). Returns the
    table with everything, the paths found and the trains left without one."""
    res = base.copy() if base is not None else ReservationTable()
    for h in held:
        res.add(h, current[h] >> 2, now, until)
    for h, p in (kept or {}).items():
        res.add_path(h, p)
    for h in order:
        res.add(h, current[h] >> 2, now, now + 1)
    planned: dict[int, TimedPath] = {}
    failed: list[int] = []
    for h in order:
        res.remove(h)
        path = search_on_map(problem, h, current[h], now, free_at[h], res, max_expansions)
        if path is None:
            failed.append(h)
            res.add(h, current[h] >> 2, now, until)
        else:
            planned[h] = path
            res.add_path(h, path)
    return res, planned, failed


def _plan_on_map_rescheduling(
    problem: PlanningProblem, trains: Sequence[int], current: Sequence[int], free_at: Sequence[int], now: int,
    max_expansions: int, rounds: int, base: Optional[ReservationTable],
) -> tuple[ReservationTable, dict[int, TimedPath], list[int]]:
    """:func:`plan_on_map` of the rescheduler (:class:`~sb3_flatland.planning.problem.Rescheduling`).

    The trains are planned leaders first (:func:`leaders_first`). A train without a path holds its cell for
    ``hold_steps`` against the others; while a path found crosses such a cell in that time, the round is repeated
    with the failed trains first (up to ``rounds``). Then, from the round with fewest failures, only the trains whose
    paths cross a failed train's cell in that time are searched again around the others, until none does. The table
    returned holds the failed trains' cells for ever, so the trains planned after these (those still to depart)
    keep out of them.
    """
    until = now + problem.rescheduling.hold_steps
    order = leaders_first(problem, trains, current)
    fewest: Optional[tuple[dict[int, TimedPath], list[int]]] = None
    for _ in range(max(rounds, 1)):
        _, planned, failed = _plan_round(problem, order, current, free_at, now, max_expansions, base, until)
        cells = {current[h] >> 2 for h in failed}
        if not any(_holds_during(p, cells, now, until) for p in planned.values()):
            fewest = (planned, failed)
            break
        if fewest is None or len(failed) < len(fewest[1]):
            fewest = (planned, failed)
        order = failed + [h for h in order if h not in failed]
    planned, failed = fewest
    while True:
        cells = {current[h] >> 2 for h in failed}
        again = [h for h in order if h in planned and _holds_during(planned[h], cells, now, until)]
        if not again:
            break
        kept = {h: p for h, p in planned.items() if h not in again}
        _, found, more = _plan_round(problem, again, current, free_at, now, max_expansions, base, until, kept, failed)
        planned = {**kept, **found}
        failed = failed + more
    res = base.copy() if base is not None else ReservationTable()
    for h in failed:
        res.add(h, current[h] >> 2, now)
    for h, p in planned.items():
        res.add_path(h, p)
    return res, planned, failed


def replan_from_state(
    problem: PlanningProblem,
    current: Sequence[int],
    active: Sequence[bool],
    free_at: Sequence[int],
    rank: Sequence[int],
    now: int,
    max_expansions: int = MAX_EXPANSIONS,
) -> ReplanResult:
    """Plan every active train from where it stands now (full replanning, see the module docstring).

    :param current: state each train stands in, -1 if off the map.
    :param active: trains to plan (not arrived; off-map trains that may still be dispatched).
    :param free_at: earliest timestep each train can stand in its next cell (0: no constraint).
    :param rank: priority of each train (smaller is planned first).
    """
    t0 = time.perf_counter()
    n = len(current)
    on_map = sorted((h for h in range(n) if active[h] and current[h] >= 0), key=lambda h: rank[h])
    paths: list[Optional[TimedPath]] = [None] * n
    res, planned, waiting = plan_on_map(problem, on_map, current, free_at, now, max_expansions)
    for h, p in planned.items():
        paths[h] = p
    for h in sorted((h for h in range(n) if active[h] and current[h] < 0), key=lambda h: rank[h]):
        s = off_map_start(problem, h, now)
        path = problem.search(h, Start(s.state, max(s.time, free_at[h])), res, max_expansions=max_expansions)
        paths[h] = path
        if path is not None:
            res.add_path(h, path)
    return ReplanResult(paths, affected=[h for h in range(n) if active[h]], accepted=True, parked=waiting,
                        planning_time_s=time.perf_counter() - t0)
