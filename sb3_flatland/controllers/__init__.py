"""Controllers answer the simulator's pending decisions; :mod:`sb3_flatland.registry` builds them by name or spec."""

from __future__ import annotations

from sb3_flatland.controllers.base import Controller, FlatlandController, HierarchicalController, RandomController
from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
from sb3_flatland.controllers.deadlock_avoidance import DeadlockAvoidanceController
from sb3_flatland.controllers.greedy import GreedyDispatcher, GreedyRouter
from sb3_flatland.controllers.maze_paper import maze_paper_controller
from sb3_flatland.controllers.policy import PolicyController, load_model
from sb3_flatland.controllers.pp import PrioritisedPlanningController
from sb3_flatland.controllers.pp_decisions import PPDecisionController

__all__ = [
    "Controller",
    "ConflictAwareDispatcher",
    "DeadlockAvoidanceController",
    "FlatlandController",
    "GreedyDispatcher",
    "GreedyRouter",
    "HierarchicalController",
    "PPDecisionController",
    "PolicyController",
    "PrioritisedPlanningController",
    "RandomController",
    "load_model",
    "maze_paper_controller",
]
