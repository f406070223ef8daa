"""Plan repair: put the trains that left the plan back into the plan that still holds for everyone else.

When the trains are driven by someone else (DAgger's student, another layer's controller, a perturbation),
some of them stop following the plan: a train takes the other branch (it is off its path), departs or runs
when the plan held it (it is early, and may have entered a cell before the train planned there first has
left: an MCP order broken), or is held when the plan moved it (it is late, and so are the trains ordered
behind it). Replanning every train from where it stands (:func:`~sb3_flatland.planning.replanning.replan_from_state`)
loses the optimised plan and cancels trains that would still fit. :func:`repair_plan` instead

1. keeps every undisturbed train's path from its current state (the controller passes the MCP projection of
   the plan without the disturbed trains, which also re-times the trains that were waiting for them);
2. replans the *disturbed* trains around them — those on the map first (by SIPP from where they stand, no
   deadline: they cannot be cancelled), then those still off the map (from their start, by T_max);
3. when a disturbed train on the map finds no path, the kept trains that would cross its cell join the
   disturbed set and the round is repeated; when none is left to add, for up to ``max_rounds`` rounds, the kept
   trains holding cells of its shortest route ahead join instead. A train still without a path holds its cell
   forever (no kept train crosses it).

:func:`repair_by_precedence` is the other way round, for a train that cannot wait where it is (it ran when
the plan held it, or took the other branch): it goes first and the kept trains in its way give way.
:func:`best_repair` tries the least change first and the others only where a train is left without a path.
Every result is conflict-free and consistent with where the trains stand now, so MCP can follow it at once.
"""

from __future__ import annotations

import time
from typing import Collection, Optional, Sequence

from sb3_flatland.planning.lns import route_from
from sb3_flatland.planning.paths import INF_TIME, TimedPath, find_conflicts, plan_score
from sb3_flatland.planning.prioritised import off_map_start
from sb3_flatland.planning.problem import PlanningProblem
from sb3_flatland.planning.replanning import ReplanResult, plan_on_map, search_on_map
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.planning.sipp import MAX_EXPANSIONS, Start


def trains_in_the_way(problem: PlanningProblem, res: ReservationTable, h: int, state: int, now: int) -> set[int]:
    """Trains of ``res`` holding a cell of train ``h``'s shortest route from ``state`` around when ``h`` could be there.

    Train ``h`` could stand on its ``i``-th route cell from ``now + i * steps_per_cell`` on; a reservation counts if it
    ends after that and starts within twice the route's travel time (a queue of a few trains ahead).
    """
    route = route_from(problem, h, state)
    spc = int(problem.steps_per_cell[h])
    horizon = now + 2 * len(route) * spc + 1
    out: set[int] = set()
    for i, s in enumerate(route):
        lo = now + i * spc
        for t_in, t_out, g, _ in res.reservations(s >> 2):
            if t_out > lo and t_in <= horizon and g != h:
                out.add(g)
    return out


def crossing_cells(res: ReservationTable, cells: dict[int, int], now: int) -> set[int]:
    """Trains of ``res`` holding any of ``cells`` (``{train without a path: its cell}``) after ``now``."""
    out: set[int] = set()
    for h, c in cells.items():
        out.update(g for _, t_out, g, _ in res.reservations(c) if t_out > now and g != h)
    return out


def repair_plan(
    problem: PlanningProblem,
    kept: Sequence[Optional[TimedPath]],
    disturbed: Collection[int],
    current: Sequence[int],
    free_at: Sequence[int],
    rank: Sequence[int],
    now: int,
    parked: Sequence[tuple[int, int]] = (),
    max_expansions: int = MAX_EXPANSIONS,
    max_rounds: int = 3,
) -> ReplanResult:
    """Replan the disturbed trains around the kept ones, growing the set only where it must (module docstring).

    :param kept: per train its path from its current state, consistent with ``now`` (None: arrived, cancelled,
        parked, or disturbed); the paths of trains not in the final disturbed set are kept unchanged.
    :param disturbed: trains to replan (not arrived; on the map or off it with a departure still to come).
    :param current: state each train stands in, -1 if off the map.
    :param free_at: earliest timestep each train can stand in its next cell.
    :param rank: priority of each train (smaller is planned first).
    :param now: current timestep.
    :param parked: ``(train, cell)`` of trains on the map without a path that are not disturbed: they hold their
        cell forever.
    :param max_rounds: rounds that add the trains in the way of a train without a path (0: only those crossing
        its cell, which consistency needs).
    :return: the repaired plan; ``affected`` the trains replanned, ``parked`` the trains on the map left without a
        path (they and the old parked trains hold their cells forever).
    """
    t0 = time.perf_counter()
    group = {int(h) for h in disturbed}
    kept_parked = dict(parked)
    if kept_parked:
        # A kept path through the cell of a train that holds it forever is not feasible: replan that train too.
        table = ReservationTable()
        table.add_paths((h, p) for h, p in enumerate(kept) if h not in group)
        group |= crossing_cells(table, kept_parked, now) - kept_parked.keys()
    rounds = 0
    while True:
        base = ReservationTable()
        for h, p in enumerate(kept):
            if p is not None and h not in group:
                base.add_path(h, p)
        for h, c in kept_parked.items():
            if h not in group:
                base.add(h, c, now)
        on_map = sorted((h for h in group if current[h] >= 0), key=lambda h: rank[h])
        res, planned, failed = plan_on_map(problem, on_map, current, free_at, now, max_expansions, base=base)
        if not failed:
            break
        held = {h: current[h] >> 2 for h in failed}
        # First the kept trains that would cross the cell of a train that cannot move on; if there are none left
        # to add, those holding cells of its way ahead.
        grow = crossing_cells(base, held, now) - group - kept_parked.keys()
        if not grow and rounds < max_rounds:
            for h in failed:
                grow |= trains_in_the_way(problem, base, h, current[h], now)
            grow -= group | kept_parked.keys()
        rounds += 1
        if not grow:
            break
        group |= grow
    paths: list[Optional[TimedPath]] = [None if h in group else p for h, p in enumerate(kept)]
    for h, p in planned.items():
        paths[h] = p
    _plan_off_map(problem, [h for h in group if current[h] < 0], kept, res, free_at, rank, now, max_expansions, paths)
    return ReplanResult(paths, affected=sorted(group), accepted=True, parked=list(failed),
                        planning_time_s=time.perf_counter() - t0)


def _conflicting(table: ReservationTable, path: TimedPath) -> bool:
    """Whether ``path`` overlaps a reservation of ``table`` in some cell, or swaps cells with one of its trains."""
    for c, t_in, t_out, frm in path.occupancy():
        for a, b, _, _ in table.reservations(c):
            if a < t_out and t_in < b:
                return True
        if frm >= 0 and any(a == t_in and f == c for a, _, _, f in table.reservations(frm)):
            return True
    return False


def _plan_off_map(
    problem: PlanningProblem, trains: Collection[int], kept: Sequence[Optional[TimedPath]], res: ReservationTable,
    free_at: Sequence[int], rank: Sequence[int], now: int, max_expansions: int, paths: list[Optional[TimedPath]],
) -> None:
    """Plan the off-map trains of a repair (by T_max, in rank order) into ``paths`` and ``res``.

    A train whose kept path still fits around ``res`` keeps it if SIPP finds nothing earlier, so a repair only
    cancels a train that neither its old path nor a new one can deliver.
    """
    deadline = problem.deadline
    for h in sorted(trains, key=lambda x: rank[x]):
        s = off_map_start(problem, h, now)
        path = problem.search(h, Start(s.state, max(s.time, free_at[h])), res, max_expansions=max_expansions)
        old = kept[h]
        if old is not None and old.arrival <= deadline and (path is None or old.arrival <= path.arrival):
            if not _conflicting(res, old):
                path = old
        paths[h] = path
        if path is not None:
            res.add_path(h, path)


def repair_by_precedence(
    problem: PlanningProblem,
    kept: Sequence[Optional[TimedPath]],
    disturbed: Collection[int],
    current: Sequence[int],
    free_at: Sequence[int],
    rank: Sequence[int],
    now: int,
    parked: Sequence[tuple[int, int]] = (),
    max_expansions: int = MAX_EXPANSIONS,
    max_rounds: int = 3,
) -> Optional[ReplanResult]:
    """The disturbed trains first: planned around where the others stand now, then the others around them.

    A train that ran when the plan held it, or took the other branch, often cannot wait where it is, so the
    trains planned through the cells ahead of it have to give way instead. Each disturbed train on the map is
    planned around the current cells of the others (held for one step) and the parked ones; the kept trains
    whose paths cross these paths are then replanned around everything else (on the map from where they stand,
    off the map by T_max). A disturbed train that finds no path even so holds its cell; a displaced train that
    cannot give way becomes one of the trains planned first, and the round is repeated (up to ``max_rounds``).
    None if no round gives a conflict-free plan.
    """
    t0 = time.perf_counter()
    n = len(current)
    held = dict(parked)
    leaders = sorted((int(h) for h in disturbed if current[h] >= 0), key=lambda h: rank[h])
    for _ in range(max_rounds):
        group = {int(h) for h in disturbed} | set(leaders)
        first = ReservationTable()
        for h, c in held.items():
            first.add(h, c, now)
        for h in range(n):
            if current[h] >= 0 and h not in group and h not in held and kept[h] is not None:
                first.add(h, current[h] >> 2, now, now + 1)
        precedence = ReservationTable()
        paths: list[Optional[TimedPath]] = [None if h in group else p for h, p in enumerate(kept)]
        stuck: list[int] = []
        for h in leaders:
            path = search_on_map(problem, h, current[h], now, free_at[h], first, max_expansions)
            paths[h] = path
            if path is None:
                stuck.append(h)  # no way out even if the others gave way: it holds its cell
                first.add(h, current[h] >> 2, now)
                precedence.add(h, current[h] >> 2, now)
            else:
                first.add_path(h, path)
                precedence.add_path(h, path)
        displaced = {h for h, p in enumerate(kept) if p is not None and h not in group and _conflicting(precedence, p)}
        group |= displaced
        base = ReservationTable()
        for h, p in enumerate(paths):
            if p is not None and h not in displaced:
                base.add_path(h, p)
        for h, c in list(held.items()) + [(h, current[h] >> 2) for h in stuck]:
            base.add(h, c, now)
        on_map = sorted((h for h in displaced if current[h] >= 0), key=lambda h: rank[h])
        res, planned, failed = plan_on_map(problem, on_map, current, free_at, now, max_expansions, base=base)
        for h in on_map:
            paths[h] = planned.get(h)
        blocked = [(c, now, INF_TIME) for c in held.values()] + [(current[h] >> 2, now, INF_TIME) for h in stuck + failed]
        if failed and find_conflicts(paths, blocked):
            # A displaced train cannot give way (e.g. it is already on the track ahead): it leads next round.
            leaders = failed + leaders
            continue
        _plan_off_map(problem, [h for h in group if current[h] < 0], kept, res, free_at, rank, now, max_expansions,
                      paths)
        if find_conflicts(paths, blocked):
            return None
        return ReplanResult(paths, affected=sorted(group), accepted=True, parked=stuck + list(failed),
                            planning_time_s=time.perf_counter() - t0)
    return None


def best_repair(
    problem: PlanningProblem,
    kept: Sequence[Optional[TimedPath]],
    disturbed: Collection[int],
    current: Sequence[int],
    free_at: Sequence[int],
    rank: Sequence[int],
    now: int,
    parked: Sequence[tuple[int, int]] = (),
    max_expansions: int = MAX_EXPANSIONS,
) -> ReplanResult:
    """The best (:func:`~sb3_flatland.planning.paths.plan_score`) of :func:`repair_plan` and :func:`repair_by_precedence`.

    First :func:`repair_plan` with only the growth consistency needs (the kept trains crossing the cell of a train
    left without a path). If it leaves a train without a path, the precedence repair is tried, and if that fails
    or leaves one too, :func:`repair_plan` growing into the trains in the way; the best plan is kept.
    """
    t0 = time.perf_counter()
    args = (problem, kept, disturbed, current, free_at, rank, now, parked, max_expansions)
    best = repair_plan(*args, max_rounds=0)
    if best.parked:
        cand = repair_by_precedence(*args)
        if cand is None or cand.parked:
            grown = repair_plan(*args)
            if cand is None or plan_score(grown.paths, problem.deadline) < plan_score(cand.paths, problem.deadline):
                cand = grown
        if plan_score(cand.paths, problem.deadline) < plan_score(best.paths, problem.deadline):
            best = cand
    best.planning_time_s = time.perf_counter() - t0
    return best
