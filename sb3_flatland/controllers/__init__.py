"""Controllers answer the simulator's pending decisions; ``make_controller(name)`` builds the named ones."""

from __future__ import annotations

from typing import Callable

from sb3_flatland.controllers.base import Controller, FlatlandController, HierarchicalController, RandomController
from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
from sb3_flatland.controllers.deadlock_avoidance import DeadlockAvoidanceController
from sb3_flatland.controllers.greedy import GreedyDispatcher, GreedyRouter
from sb3_flatland.errors import UnknownNameError

#: Named controllers for the CLI and the evaluator.
CONTROLLERS: dict[str, Callable[[], Controller]] = {
    "greedy": lambda: HierarchicalController(GreedyDispatcher(), GreedyRouter(), name="greedy"),
    "conflict_aware": lambda: HierarchicalController(ConflictAwareDispatcher(), GreedyRouter(), name="conflict_aware"),
    "dla": lambda: DeadlockAvoidanceController(),
    "random": lambda: RandomController(seed=0),
}

#: One-line descriptions shown by ``scripts/evaluate.py --help``.
DESCRIPTIONS = {
    "greedy": "GreedyDispatcher + GreedyRouter: dispatch as soon as possible, always the shortest path",
    "conflict_aware": "ConflictAwareDispatcher (paper's MADS init heuristic, k=2) + GreedyRouter",
    "dla": "Deadlock Avoidance policy of flatland-baselines (Flatland-level actions)",
    "random": "uniformly random allowed decisions (seed 0)",
}


def make_controller(name: str) -> Controller:
    """Build a controller by name (see :data:`CONTROLLERS`).

    :raises UnknownNameError: for an unknown name.
    """
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise UnknownNameError(f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}") from None
    return factory()


__all__ = [
    "CONTROLLERS",
    "Controller",
    "ConflictAwareDispatcher",
    "DeadlockAvoidanceController",
    "FlatlandController",
    "GreedyDispatcher",
    "GreedyRouter",
    "HierarchicalController",
    "RandomController",
    "make_controller",
]
