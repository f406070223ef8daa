"""Priority orderings for prioritised planning: which train is planned first.

A train planned earlier sees fewer reservations, so the ordering decides who waits. All orderings break ties
by train handle, so they are deterministic.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

import numpy as np

from sb3_flatland.planning.problem import PlanningProblem

_KEYS: dict[str, Callable[[PlanningProblem, int], tuple]] = {
    # Trains that can leave first go first (what a timetable would do).
    "earliest_departure": lambda p, h: (int(p.earliest_entry[h]), h),
    # Trains closest to missing T_max go first: they have the least room to wait.
    "least_slack": lambda p, h: (p.slack(h), h),
    # Long trips go first: they cross most of the network and are the hardest to fit in later.
    "longest_first": lambda p, h: (-p.travel_time(h), h),
    # Short trips go first: many quick arrivals (greedy for the arrival count).
    "shortest_first": lambda p, h: (p.travel_time(h), h),
    # Fast trains go first (Flatland challenge convention with mixed speeds), long trips first among equals.
    "fastest_first": lambda p, h: (int(p.steps_per_cell[h]), -p.travel_time(h), h),
}

#: Names accepted by :func:`priority_order`.
ORDERINGS: tuple[str, ...] = tuple(_KEYS) + ("random",)


def check_ordering(name: str) -> str:
    """Return ``name`` if it is a known ordering.

    :raises ValueError: naming the unknown ordering and the known ones.
    """
    if name not in ORDERINGS:
        raise ValueError(f"unknown ordering {name!r}; known: {', '.join(ORDERINGS)}")
    return name


def priority_order(
    name: str, problem: PlanningProblem, trains: Optional[Sequence[int]] = None, rng: Optional[np.random.Generator] = None
) -> list[int]:
    """Trains in the order they are planned, highest priority first.

    :param name: one of :data:`ORDERINGS`.
    :param trains: the trains to order (all by default).
    :param rng: random generator for ``"random"`` (seed 0 if omitted).
    :raises ValueError: for an unknown name.
    """
    check_ordering(name)
    hs = list(range(problem.n_trains)) if trains is None else [int(h) for h in trains]
    if name == "random":
        rng = rng if rng is not None else np.random.default_rng(0)
        return [hs[i] for i in rng.permutation(len(hs))]
    key = _KEYS[name]
    return sorted(hs, key=lambda h: key(problem, h))
