"""Prioritised planning (PP) with SIPP, minimum-communication execution and replanning after malfunctions.

The method of the 2020 Flatland challenge winner (Li et al., ICAPS 2021), on speed-1 trains:

- :mod:`.paths`: timed paths and the plan score; :func:`find_conflicts` checks a plan against Flatland's rules.
- :mod:`.reservations`: which train holds which cell when, and the safe intervals left.
- :mod:`.sipp`: safe-interval path planning of one train, with a virtual off-map start.
- :mod:`.problem`: the static planning instance of an episode, and how it is planned from a state the plan did not
  make (:class:`Rescheduling`, the rescheduler).
- :mod:`.orderings`: priority orderings.
- :mod:`.prioritised`: planning in priority order, and the search over random orderings.
- :mod:`.mcp`: the minimum-communication execution policy and its projection ahead in time.
- :mod:`.replanning`: partial replanning after malfunctions, full replanning after losing track, and the trains on
  the map planned from where they stand (:func:`plan_on_map`, leaders first for the rescheduler).
- :mod:`.repair`: plan repair when the trains leave the plan (foreign actions).

:class:`sb3_flatland.controllers.pp.PrioritisedPlanningController` puts them together.
"""

from sb3_flatland.planning.mcp import DeadlockError, MCPSchedule, project
from sb3_flatland.planning.orderings import ORDERINGS, check_ordering, priority_order
from sb3_flatland.planning.paths import INF_TIME, TimedPath, find_conflicts, plan_score
from sb3_flatland.planning.prioritised import PlanResult, off_map_start, plan_in_order, plan_with_search
from sb3_flatland.planning.problem import PlanningProblem, Rescheduling, successor_lists
from sb3_flatland.planning.repair import best_repair, repair_by_precedence, repair_plan
from sb3_flatland.planning.replanning import (
    ReplanResult, leaders_first, plan_on_map, replan_after_malfunction, replan_from_state,
)
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.planning.sipp import MAX_EXPANSIONS, Start, sipp

__all__ = [
    "DeadlockError",
    "INF_TIME",
    "MAX_EXPANSIONS",
    "MCPSchedule",
    "ORDERINGS",
    "PlanResult",
    "PlanningProblem",
    "ReplanResult",
    "Rescheduling",
    "ReservationTable",
    "Start",
    "TimedPath",
    "check_ordering",
    "find_conflicts",
    "leaders_first",
    "off_map_start",
    "plan_in_order",
    "plan_on_map",
    "plan_score",
    "plan_with_search",
    "priority_order",
    "project",
    "best_repair",
    "repair_by_precedence",
    "repair_plan",
    "replan_after_malfunction",
    "replan_from_state",
    "sipp",
    "successor_lists",
]
