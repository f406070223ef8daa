"""Prioritised planning: plan trains one at a time, each by SIPP around the reservations of those before it.

Trains whose search fails (no conflict-free path arriving by T_max, or the search budget ran out) get no path:
they are *cancelled*, i.e. never dispatched. :func:`plan_with_search` runs the chosen ordering and then random
orderings while a time budget lasts and keeps the best plan (most arrivals, then least total arrival time),
as in Li et al. (ICAPS 2021), "Scalable Rail Planning and Replanning: Winning the 2020 Flatland Challenge".
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from sb3_flatland.planning.orderings import check_ordering, priority_order
from sb3_flatland.planning.paths import INF_TIME, TimedPath, plan_score
from sb3_flatland.planning.problem import PlanningProblem
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.planning.sipp import MAX_EXPANSIONS, Start


@dataclass
class PlanResult:
    """Outcome of a planning run.

    :ivar paths: one path per train, None for cancelled trains.
    :ivar order: the priority order that produced ``paths``.
    :ivar score: :func:`~sb3_flatland.planning.paths.plan_score` of ``paths``.
    :ivar orders_tried: complete orderings evaluated.
    :ivar planning_time_s: wall time in seconds.
    :ivar budget_exceeded: the time budget ran out (the search stopped early; if it ran out during the first
        ordering, the trains not yet planned are cancelled).
    """

    paths: list[Optional[TimedPath]]
    order: list[int]
    score: tuple[int, int]
    orders_tried: int = 1
    planning_time_s: float = 0.0
    budget_exceeded: bool = False
    scores: list[tuple[int, int]] = field(default_factory=list)


def off_map_start(problem: PlanningProblem, h: int, now: int = 0) -> Start:
    """Search start of a train waiting off the map: its start state, from its earliest entry (and after ``now``)."""
    return Start(int(problem.start_state[h]), max(int(problem.earliest_entry[h]), now + 1), on_map=False)


def plan_in_order(
    problem: PlanningProblem,
    order: Sequence[int],
    reservations: Optional[ReservationTable] = None,
    starts: Optional[dict[int, Start]] = None,
    deadline: Optional[int] = None,
    max_expansions: int = MAX_EXPANSIONS,
    stop_at: Optional[float] = None,
    max_failures: Optional[int] = None,
    now: int = 0,
) -> tuple[dict[int, Optional[TimedPath]], bool]:
    """Plan ``order``'s trains one after the other; each path is reserved before the next train is planned.

    :param reservations: cells already held (e.g. by trains that keep their paths); extended in place.
        A fresh table if omitted.
    :param starts: search start per train (default: off the map at its earliest entry after ``now``).
    :param deadline: latest arrival (default: T_max).
    :param stop_at: ``time.perf_counter()`` value after which the remaining trains are not planned (None paths).
    :param max_failures: stop (returning what was planned) once more trains than this have failed; the
        random-order search uses it to abandon orderings that cannot beat the best one.
    :return: ``({train: path or None}, completed)``; ``completed`` is False if ``stop_at`` or ``max_failures``
        cut the run short.
    """
    res = reservations if reservations is not None else ReservationTable()
    deadline = problem.deadline if deadline is None else deadline
    out: dict[int, Optional[TimedPath]] = {}
    failures = 0
    for i, h in enumerate(order):
        if stop_at is not None and time.perf_counter() > stop_at:
            out.update({int(x): None for x in order[i:]})
            return out, False
        start = starts[h] if starts is not None and h in starts else off_map_start(problem, h, now)
        path = problem.search(h, start, res, deadline, max_expansions)
        out[int(h)] = path
        if path is None:
            failures += 1
            if max_failures is not None and failures > max_failures:
                out.update({int(x): None for x in order[i + 1:]})
                return out, False
        else:
            res.add_path(int(h), path)
    return out, True


def plan_with_search(
    problem: PlanningProblem,
    ordering: str = "least_slack",
    n_random_orders: int = 0,
    seed: int = 0,
    time_budget_s: float = INF_TIME,
    max_expansions: int = MAX_EXPANSIONS,
    now: int = 0,
) -> PlanResult:
    """Prioritised planning of all trains (off the map at time ``now``) with ``ordering``, then random orderings.

    :param ordering: name from :data:`~sb3_flatland.planning.orderings.ORDERINGS` for the first ordering.
    :param n_random_orders: further random orderings to try (seeded by ``seed``); the best plan is kept.
    :param time_budget_s: wall-clock budget in seconds. Orderings still running when it ends are abandoned
        (the best complete plan is kept); if it ends during the first ordering, the unplanned trains are
        cancelled. The search never blocks longer than the budget plus one SIPP call.
    :raises ValueError: for an unknown ordering name.
    """
    check_ordering(ordering)
    t0 = time.perf_counter()
    stop_at = t0 + time_budget_s if time_budget_s < INF_TIME else None
    rng = np.random.default_rng(seed)
    n = problem.n_trains
    order = priority_order(ordering, problem, rng=rng)
    paths_d, complete = plan_in_order(problem, order, max_expansions=max_expansions, stop_at=stop_at, now=now)
    best = PlanResult([paths_d[h] for h in range(n)], order, (0, 0), budget_exceeded=not complete)
    best.score = plan_score(best.paths, problem.deadline)
    best.scores.append(best.score)
    tried = 1
    for _ in range(n_random_orders):
        if not complete or (stop_at is not None and time.perf_counter() > stop_at):
            best.budget_exceeded = True
            break
        order = priority_order("random", problem, rng=rng)
        max_fail = n + best.score[0]  # trains the best plan cancels: more failures cannot win
        paths_d, complete = plan_in_order(problem, order, max_expansions=max_expansions, stop_at=stop_at,
                                          max_failures=max_fail, now=now)
        if not complete:
            # Abandoned: too many failures (cannot win) or out of time (checked at the loop head).
            complete = stop_at is None or time.perf_counter() <= stop_at
            continue
        tried += 1
        paths = [paths_d[h] for h in range(n)]
        score = plan_score(paths, problem.deadline)
        best.scores.append(score)
        if score < best.score:
            best.paths, best.order, best.score = paths, order, score
    best.orders_tried = tried
    best.planning_time_s = time.perf_counter() - t0
    return best
