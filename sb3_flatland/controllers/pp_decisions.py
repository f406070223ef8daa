"""``pp_decisions``: prioritised planning carried out only through the views' actions.

The expert that behavioural cloning imitates and the ceiling of any learned MADS + MAPF agent: the plan of
:class:`~sb3_flatland.controllers.pp.PrioritisedPlanningController` (planned with waits only where the
simulator's decision set can hold a train), answered decision by decision as Dispatch/Wait and
Planned/Deviate/Stop in a step-skipping simulator. Trains between decisions follow their shortest path, as for
every decision-level controller; the planner follows the simulator by itself and replans when trains leave
its plan (e.g. when it answers only one layer and another controller the other).
"""

from __future__ import annotations

from typing import Iterable, Optional, Sequence

from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.pp import PrioritisedPlanningController
from sb3_flatland.planning.problem import Rescheduling
from sb3_flatland.sim.decisions import Decision, DecisionKind
from sb3_flatland.sim.simulator import Simulator

#: The rescheduler's options (the registry's ``rescheduler`` and its parts, the planner the shipped ``maze`` reads):
#: told to the shield, given-up trains retried, leaders first and soft holds when planning the trains on the map.
RESCHEDULER_OPTIONS = dict(tell_shield=True, retry_cancelled=True, rescheduling=Rescheduling())


class PPDecisionController(Controller):
    """Prioritised planning answering decisions (Dispatch/Wait, Planned/Deviate/Stop) of a step-skipping simulator.

    :param kinds: the decision kinds it answers (both by default; one, to serve as a dispatcher or router part).
    :param name: label in result files.
    :param tell_shield: under a shield, also tell it which trains the plan moves at each timestep and that the plan's
        routes bind (:attr:`~sb3_flatland.sim.shield.Shield.intent_source`, ``binding``), so that only the moves the
        plan makes claim track (as a router part alone it tells nothing: another controller dispatches).
    :param planner_kwargs: passed to :class:`PrioritisedPlanningController` (``wait_at_decisions_only`` is True).
    :raises ValueError: for a simulator that does not skip steps (a decision-level controller's simulator).
    """

    def __init__(self, kinds: Optional[Iterable[DecisionKind]] = None, name: str = "pp_decisions",
                 tell_shield: bool = False, **planner_kwargs) -> None:
        self.tell_shield = tell_shield
        self.planner = PrioritisedPlanningController(wait_at_decisions_only=True, **planner_kwargs)
        self.masked_moves = 0
        if kinds is not None:
            self.kinds = frozenset(kinds)
        self.name = name

    def __repr__(self) -> str:
        return f"PPDecisionController(kinds={sorted(k.name for k in self.kinds)}, planner={self.planner!r})"

    def reset(self, sim: Simulator) -> None:
        #: Decisions of this episode where the plan moved a train and the shield masked the move.
        self.masked_moves = 0
        if not sim.skip_steps:
            raise ValueError("pp_decisions answers decisions: give it a step-skipping Simulator (skip_steps=True)")
        self.planner.reset(sim)
        if sim.shield is not None and DecisionKind.ROUTING in self.kinds:
            sim.shield.route_source = self.planner.intended_route  # the shield checks the routes the plan takes
            # Told, only the plan's own moves claim track: its Deviates not taken and its trains held claim none first.
            told = self.tell_shield and DecisionKind.DISPATCH in self.kinds
            sim.shield.intent_source = (lambda: self.planner.moving(sim)) if told else None
            sim.shield.binding = told
            sim.refresh_masks()

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        out = {}
        for d in decisions:
            planned = self.planner.planned_action(sim, d)
            out[d.handle] = d.or_hold(planned)
            if out[d.handle] != planned:
                self.masked_moves += 1  # the shield masked a move of the plan
        return out
