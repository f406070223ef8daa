"""Controllers answer the simulator's pending decisions; ``make_controller(name)`` builds the named ones."""

from __future__ import annotations

from typing import Callable

from sb3_flatland.controllers.base import Controller, FlatlandController, HierarchicalController, RandomController
from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
from sb3_flatland.controllers.deadlock_avoidance import DeadlockAvoidanceController
from sb3_flatland.controllers.greedy import GreedyDispatcher, GreedyRouter
from sb3_flatland.controllers.policy import PolicyController, load_model, resolve_partner
from sb3_flatland.controllers.maze import maze_controller
from sb3_flatland.controllers.pp_decisions import PPDecisionController
from sb3_flatland.controllers.prioritised import PrioritisedPlanningController
from sb3_flatland.errors import UnknownNameError
from sb3_flatland.sim.decisions import DecisionKind

#: Named controllers for the CLI and the evaluator.
CONTROLLERS: dict[str, Callable[[], Controller]] = {
    "greedy": lambda: HierarchicalController(GreedyDispatcher(), GreedyRouter(), name="greedy"),
    "conflict_aware": lambda: HierarchicalController(ConflictAwareDispatcher(), GreedyRouter(), name="conflict_aware"),
    "dla": lambda: DeadlockAvoidanceController(),
    "random": lambda: RandomController(seed=0),
    "pp": lambda: PrioritisedPlanningController(),
    "pp_decisions": lambda: PPDecisionController(),
    "pp_decisions_full_replan": lambda: PPDecisionController(repair=False, name="pp_decisions_full_replan"),
    "maze": lambda: maze_controller(),
}

#: Named single-layer controllers usable as a view's partner.
PARTNERS: dict[DecisionKind, dict[str, Callable[[], Controller]]] = {
    DecisionKind.DISPATCH: {
        "greedy": GreedyDispatcher,
        "conflict_aware": ConflictAwareDispatcher,
        "pp_decisions": lambda: PPDecisionController(kinds={DecisionKind.DISPATCH}, name="pp_decisions_dispatcher"),
        "pp_decisions_full_replan": lambda: PPDecisionController(kinds={DecisionKind.DISPATCH}, repair=False,
                                                                 name="pp_decisions_full_replan_dispatcher"),
        "random": lambda: RandomController(seed=0, kinds={DecisionKind.DISPATCH}),
    },
    DecisionKind.ROUTING: {
        "greedy": GreedyRouter,
        "pp_decisions": lambda: PPDecisionController(kinds={DecisionKind.ROUTING}, name="pp_decisions_router"),
        "pp_decisions_full_replan": lambda: PPDecisionController(kinds={DecisionKind.ROUTING}, repair=False,
                                                                 name="pp_decisions_full_replan_router"),
        "random": lambda: RandomController(seed=0, kinds={DecisionKind.ROUTING}),
    },
}

#: One-line descriptions shown by ``scripts/evaluate.py --help``.
DESCRIPTIONS = {
    "greedy": "GreedyDispatcher + GreedyRouter: dispatch as soon as possible, always the shortest path",
    "conflict_aware": "ConflictAwareDispatcher (paper's MADS init heuristic, k=2) + GreedyRouter",
    "dla": "Deadlock Avoidance policy of flatland-baselines (Flatland-level actions)",
    "random": "uniformly random allowed decisions (seed 0)",
    "pp": "prioritised planning: SIPP in longest-first order + LNS, MCP execution, replanning on malfunctions",
    "pp_decisions": "the same plans carried out only through Dispatch/Wait + Planned/Deviate/Stop decisions "
    "(the imitation expert; also a DISPATCHER or ROUTER part)",
    "pp_decisions_full_replan": "pp_decisions before plan repair: when the trains leave its plan it replans every "
    "train from where it stands (for comparison)",
    "maze": "the shipped Maze-Flatland agent: learned MADS dispatcher + learned MAPF router (sb3_flatland/models/, "
    "behavioural cloning + DAgger of pp_decisions)",
}


def make_controller(name: str) -> Controller:
    """Build a controller from its spec.

    A spec is a name of :data:`CONTROLLERS`; ``mcts(SIMS,DEPTH):SPEC`` (:mod:`sb3_flatland.controllers.search`,
    MCTS online over the base controller SPEC); ``perturbed(EPS[,MODE[,LAYERS[,KINDS]]]):SPEC``
    (:mod:`sb3_flatland.controllers.perturbed`, SPEC's answers some replaced); ``DISPATCHER+ROUTER`` where each part is a partner name
    of :data:`PARTNERS` or the path of a trained model of that layer (e.g.
    ``conflict_aware+logs/maskable_ppo/routing_1/best_model.zip``; a joint model of the timestep view may stand
    for either part); or the path of a trained model of the monolithic or the timestep view.

    :raises UnknownNameError: for an unknown name.
    :raises PartnerModelError: for a model file of the wrong view.
    """
    if name in CONTROLLERS:
        return CONTROLLERS[name]()
    from sb3_flatland.controllers.search import is_mcts_spec, mcts_controller

    if is_mcts_spec(name):
        return mcts_controller(name)
    from sb3_flatland.controllers.perturbed import is_perturbed_spec, perturbed_controller

    if is_perturbed_spec(name):
        return perturbed_controller(name)
    if "+" in name:
        dispatcher, router = name.split("+", 1)
        return HierarchicalController(
            resolve_partner(dispatcher, DecisionKind.DISPATCH), resolve_partner(router, DecisionKind.ROUTING), name=name
        )
    if name.endswith(".zip"):
        return PolicyController.load(name, view=("monolithic", "timestep"), name=name)
    raise UnknownNameError(
        f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}, DISPATCHER+ROUTER, mcts(SIMS,DEPTH):SPEC, "
        "perturbed(EPS):SPEC, "
        "or a monolithic or timestep model .zip"
    )


__all__ = [
    "CONTROLLERS",
    "Controller",
    "ConflictAwareDispatcher",
    "DeadlockAvoidanceController",
    "FlatlandController",
    "GreedyDispatcher",
    "GreedyRouter",
    "HierarchicalController",
    "PARTNERS",
    "PPDecisionController",
    "PolicyController",
    "RandomController",
    "load_model",
    "resolve_partner",
    "make_controller",
    "maze_controller",
]
