"""The rescheduler run beside a learned router, read as the plan's row of the MAPF ``plan`` layout.

A router trained on the ``plan`` layout (:mod:`sb3_flatland.observations.mapf`) sees, beside the paper's rows,
what the rescheduler has planned for the deciding train: whether it has a path, how long until it moves it next
and the answer it would give. The rescheduler here is the registry's ``rescheduler_router`` part (the router part
that ``greedy+rescheduler`` runs): it follows the states the learned router and the dispatcher make, repairing and
replanning when trains leave its plan, and under the shield it tells the shield its intended routes. It decides
nothing itself; a router that copied its answers would be ``rescheduler`` as a router part.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from sb3_flatland.controllers.pp_decisions import RESCHEDULER_OPTIONS, PPDecisionController
from sb3_flatland.observations.mapf import PLAN_FEATURES, PLAN_LAYOUT
from sb3_flatland.observations.student_inputs import planned_waits
from sb3_flatland.sim.decisions import Decision, DecisionKind
from sb3_flatland.sim.simulator import Simulator


def rescheduler_router() -> PPDecisionController:
    """The rescheduler as a router part (the registry's ``rescheduler_router``)."""
    return PPDecisionController(frozenset({DecisionKind.ROUTING}), repair=True, name="rescheduler_router",
                                **RESCHEDULER_OPTIONS)


class PlanBeside:
    """The plan's row (:data:`~sb3_flatland.observations.mapf.PLAN_FEATURES`) from a rescheduler run beside the
    router; implements :class:`~sb3_flatland.observations.builders.PlanRows`. A fresh planner each episode."""

    def __init__(self) -> None:
        self.planner: Optional[PPDecisionController] = None
        self.sim: Optional[Simulator] = None

    @classmethod
    def for_layout(cls, mapf_layout: str) -> Optional["PlanBeside"]:
        """A fresh planner for a routing observation of ``mapf_layout``: one for the ``plan`` layout, else None."""
        return cls() if mapf_layout == PLAN_LAYOUT else None

    def reset(self, sim: Simulator) -> None:
        self.sim = sim
        self.planner = rescheduler_router()
        self.planner.reset(sim)

    def rows(self, decisions: Sequence[Decision]) -> np.ndarray:
        """float32 ``[m, 5]``: has_plan, planned_wait and the planner's answer one-hot, per routing decision."""
        answers = self.planner.act(self.sim, decisions)  # asked every timestep the router is: the plan follows
        out = np.zeros((len(decisions), len(PLAN_FEATURES)), dtype=np.float32)
        wait = planned_waits(self.planner.planner.schedule, self.sim.elapsed_steps, [d.handle for d in decisions])
        out[:, 0], out[:, 1] = wait[:, 1], wait[:, 0]
        out[np.arange(len(decisions)), 2 + np.array([answers[d.handle] for d in decisions], dtype=np.int64)] = 1.0
        return out

    def __repr__(self) -> str:
        return "PlanBeside(rescheduler_router)"
