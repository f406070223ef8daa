"""Large-neighbourhood search (LNS) over a prioritised plan: fit cancelled trains in by replanning their blockers.

Each iteration picks a cancelled train ``c`` and a few planned trains that hold cells of ``c``'s shortest route
around the times ``c`` would need them (its *blockers*), drops their paths, replans ``c`` and them in a random
order around everyone else, and keeps the result only if the plan scores better (more arrivals by T_max, then
less total arrival time); otherwise the old paths are restored. Every accepted plan is conflict-free, so the
search can stop after any iteration (the iteration budget, or an optional time cap) with a valid plan. This is the LNS idea of Li et al. (ICAPS
2021), with neighbourhoods aimed at the objective that matters here: trains delivered.
"""

from __future__ import annotations

import time
from typing import Optional, Sequence

import numpy as np

from sb3_flatland.planning.paths import INF_TIME, TimedPath, plan_score
from sb3_flatland.planning.prioritised import off_map_start
from sb3_flatland.planning.problem import PlanningProblem
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.planning.sipp import MAX_EXPANSIONS


def route_from(problem: PlanningProblem, h: int, state: int) -> list[int]:
    """States of train ``h``'s shortest route from ``state`` to its target (greedy on the heuristic; [] if none)."""
    hs = problem.heuristics[h]
    if hs[state] >= INF_TIME:
        return []
    s = int(state)
    route = [s]
    while hs[s] > 0:
        s = min(problem.successors[s], key=lambda x: hs[x])
        route.append(s)
    return route


def shortest_route(problem: PlanningProblem, h: int) -> list[int]:
    """States of train ``h``'s shortest route from its start to its target (greedy on the heuristic)."""
    return route_from(problem, h, int(problem.start_state[h]))


def blockers(problem: PlanningProblem, reservations: ReservationTable, c: int, now: int = 0) -> dict[int, int]:
    """Planned trains holding a cell of cancelled train ``c``'s shortest route while ``c`` could be there.

    :return: ``{train: number of route cells it holds in c's window}``; ``c`` could stand on its ``i``-th route
        cell from ``i`` steps after its earliest entry until ``i`` steps before the latest arrival allowing T_max.
    """
    route = shortest_route(problem, c)
    spc = int(problem.steps_per_cell[c])
    e0 = off_map_start(problem, c, now).time
    last = len(route) - 1
    counts: dict[int, int] = {}
    for i, s in enumerate(route):
        lo, hi = e0 + i * spc, problem.deadline - (last - i) * spc
        for t_in, t_out, h, _ in reservations.reservations(s >> 2):
            if t_in <= hi and t_out > lo and h != c:
                counts[h] = counts.get(h, 0) + 1
    return counts


def improve_lns(
    problem: PlanningProblem,
    paths: Sequence[Optional[TimedPath]],
    time_budget_s: Optional[float] = None,
    seed: int = 0,
    neighbourhood: int = 4,
    max_iterations: int = 1_000,
    max_expansions: int = MAX_EXPANSIONS,
    now: int = 0,
) -> tuple[list[Optional[TimedPath]], int, int]:
    """Improve a plan made before any departure by LNS until the iterations (or the time cap) run out, or none is cancelled.

    :param paths: a conflict-free plan made at time ``now`` with every train off the map; not modified.
    :param time_budget_s: optional wall-clock cap in seconds (checked between iterations; None: only
        ``max_iterations`` bounds the search, so the result is the same on any machine).
    :param neighbourhood: blockers dropped per iteration (at most).
    :return: ``(paths, iterations, accepted)``.
    """
    t_end = None if time_budget_s is None else time.perf_counter() + time_budget_s
    rng = np.random.default_rng(seed)
    cur = list(paths)
    score = plan_score(cur, problem.deadline)
    res = ReservationTable()
    res.add_paths(enumerate(cur))
    it = accepted = 0
    while it < max_iterations and (t_end is None or time.perf_counter() < t_end):
        cancelled = [h for h, p in enumerate(cur)
                     if p is None and off_map_start(problem, h, now).time + problem.travel_time(h) <= problem.deadline]
        if not cancelled:
            break
        it += 1
        c = int(cancelled[rng.integers(len(cancelled))])
        counts = blockers(problem, res, c, now)
        if not counts:
            continue
        cand = np.array(sorted(counts))
        weights = np.array([counts[h] for h in cand], dtype=float)
        k = min(neighbourhood, len(cand))
        drop = [int(h) for h in rng.choice(cand, size=k, replace=False, p=weights / weights.sum())]
        group = [c] + drop
        order = [group[i] for i in rng.permutation(len(group))]
        old = {h: cur[h] for h in group}
        for h in drop:
            res.remove(h)
        new: dict[int, Optional[TimedPath]] = {}
        for h in order:
            p = problem.search(h, off_map_start(problem, h, now), res, max_expansions=max_expansions)
            new[h] = p
            if p is not None:
                res.add_path(h, p)
        trial = list(cur)
        for h, p in new.items():
            trial[h] = p
        trial_score = plan_score(trial, problem.deadline)
        if trial_score < score:
            cur, score = trial, trial_score
            accepted += 1
        else:
            for h in group:
                res.remove(h)
            for h in group:
                if old[h] is not None:
                    res.add_path(h, old[h])
    return cur, it, accepted
