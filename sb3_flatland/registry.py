"""The named controllers, and the one place a spec becomes a controller.

Every named controller is one :class:`ControllerEntry`: how to build it for both layers, its one-line
description (``scripts/evaluate.py --help``), its single-layer parts where it can be a view's partner or one
side of ``DISPATCHER+ROUTER``, and whether it can label imitation data (an *expert*: a controller of both layers
whose answers are recorded as labels). Add one with :func:`register_controller`.

:func:`make_controller` builds any spec of the grammar of :mod:`sb3_flatland.specs`; :func:`resolve_partner`
builds one layer's part; :func:`make_expert` an expert (a labelling entry, or an ``mcts(...)`` search).

This module sits above ``controllers/`` and below the views, the evaluator and the training loop, which reach
the controllers by name through it (``envs/`` imports no module of ``controllers/``).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

from sb3_flatland.controllers.base import Controller, HierarchicalController, RandomController
from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
from sb3_flatland.controllers.deadlock_avoidance import DeadlockAvoidanceController
from sb3_flatland.controllers.forecast_rule import ForecastRuleController
from sb3_flatland.controllers.greedy import GreedyDispatcher, GreedyRouter
from sb3_flatland.controllers.guarded import GuardedDispatcher
from sb3_flatland.controllers.judge import JudgeDispatcher
from sb3_flatland.controllers.maze_paper import maze_paper_controller
from sb3_flatland.controllers.mcts import DEFAULT_CONFIDENT, DEFAULT_DEPTH, DEFAULT_SIMULATIONS, MCTSController
from sb3_flatland.controllers.mcts_planner import MCTSConfig, MCTSConfigError
from sb3_flatland.controllers.perturbed import KINDS, PerturbedController
from sb3_flatland.controllers.plan_reading import PlanReadingController
from sb3_flatland.controllers.policy import PolicyController
from sb3_flatland.controllers.pp import PrioritisedPlanningController
from sb3_flatland.controllers.pp_decisions import RESCHEDULER_OPTIONS, PPDecisionController
from sb3_flatland.errors import PartnerModelError, UnknownNameError
from sb3_flatland.models import model_path
from sb3_flatland.observations.student_inputs import LAYERS as STUDENT_LAYERS
from sb3_flatland.planning.problem import Rescheduling
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.specs import GUARD_PREFIX, JUDGE_SUFFIX, SHIPPED_JUDGE, Guarded, Named, Pair, Perturbed, Search, Spec, parse_spec

@dataclass(frozen=True)
class ControllerEntry:
    """A named controller.

    :param build: a picklable callable returning the controller of both layers.
    :param description: one line for ``--help``.
    :param dispatcher: builds its dispatch part alone (None: it is no dispatcher partner).
    :param router: builds its routing part alone (None: it is no routing partner).
    :param labels: it can be an imitation expert (its answers label recorded decisions).
    """

    build: Callable[[], Controller]
    description: str
    dispatcher: Optional[Callable[[], Controller]] = None
    router: Optional[Callable[[], Controller]] = None
    labels: bool = False

    def part(self, kind: DecisionKind) -> Optional[Callable[[], Controller]]:
        """The factory of its ``kind`` part, or None."""
        return self.dispatcher if kind == DecisionKind.DISPATCH else self.router


#: Named controllers, in the order of ``--help``.
REGISTRY: dict[str, ControllerEntry] = {}


def register_controller(name: str, entry: ControllerEntry) -> None:
    """Make ``entry`` known as ``name`` to every script, the evaluator, the views (as a partner) and the imitation
    loop (as an expert, when it labels).

    :raises ValueError: for a name the spec grammar would read as something else.
    """
    if not isinstance(parse_spec(name), Named) or name.endswith(".zip") or name.startswith(GUARD_PREFIX):
        raise ValueError(f"{name!r} cannot name a controller: it reads as a spec of another form")
    REGISTRY[name] = entry


def _pp_decisions(kinds=None, repair: bool = True, name: str = "pp_decisions", shield_rule: bool = False,
                  retry_cancelled: bool = False, tell_shield: bool = False,
                  rescheduling: Optional[Rescheduling] = None) -> Callable[[], Controller]:
    def build() -> Controller:
        return PPDecisionController(**({} if kinds is None else {"kinds": kinds}), repair=repair, name=name,
                                    shield_rule=shield_rule, retry_cancelled=retry_cancelled, tell_shield=tell_shield,
                                    rescheduling=rescheduling)

    return build


def _pp_decisions_entry(name: str, description: str, **options) -> ControllerEntry:
    """A ``pp_decisions`` variant of both layers and its ``NAME_dispatcher`` and ``NAME_router`` parts, an expert."""
    return ControllerEntry(_pp_decisions(name=name, **options), description,
                           _pp_decisions(_DISPATCH, name=f"{name}_dispatcher", **options),
                           _pp_decisions(_ROUTING, name=f"{name}_router", **options), labels=True)


def _random(kinds=None) -> Callable[[], Controller]:
    def build() -> Controller:
        return RandomController(seed=0, **({} if kinds is None else {"kinds": kinds}))

    return build


def _shipped_judge() -> Controller:
    return JudgeDispatcher.load(model_path("judge_dispatch"), name="judge_dispatch")


def _maze() -> Controller:
    """The shipped plan-reading agent: its students of both layers, the rescheduler beside them."""
    return PlanReadingController({layer: model_path(f"maze_{layer}") for layer in STUDENT_LAYERS},
                                 planner=_pp_decisions(name="rescheduler", **RESCHEDULER_OPTIONS),
                                 name="maze")


def _pair(dispatcher: Callable[[], Controller], router: Callable[[], Controller], name: str) -> Callable[[], Controller]:
    def build() -> Controller:
        return HierarchicalController(dispatcher(), router(), name=name)

    return build


_DISPATCH, _ROUTING = frozenset({DecisionKind.DISPATCH}), frozenset({DecisionKind.ROUTING})
for _name, _entry in {
    "greedy": ControllerEntry(_pair(GreedyDispatcher, GreedyRouter, "greedy"),
                              "GreedyDispatcher + GreedyRouter: dispatch as soon as possible, always the shortest path",
                              GreedyDispatcher, GreedyRouter, labels=True),
    "conflict_aware": ControllerEntry(_pair(ConflictAwareDispatcher, GreedyRouter, "conflict_aware"),
                                      "ConflictAwareDispatcher (paper's MADS init heuristic, k=2) + GreedyRouter",
                                      ConflictAwareDispatcher, labels=True),
    "dla": ControllerEntry(DeadlockAvoidanceController,
                           "Deadlock Avoidance policy of flatland-baselines (Flatland-level actions)"),
    "random": ControllerEntry(_random(), "uniformly random allowed decisions (seed 0)", _random(_DISPATCH),
                              _random(_ROUTING)),
    "pp": ControllerEntry(PrioritisedPlanningController,
                          "prioritised planning: SIPP in longest-first order + LNS, MCP execution, replanning on "
                          "malfunctions"),
    "pp_decisions": _pp_decisions_entry(
        "pp_decisions", "the same plans carried out only through Dispatch/Wait + Planned/Deviate/Stop decisions "
        "(the imitation expert; also a DISPATCHER or ROUTER part)"),
    # The expert before plan repair (it replans everyone when trains leave its plan): the probe's other labels.
    "pp_decisions_full_replan": _pp_decisions_entry(
        "pp_decisions_full_replan",
        "pp_decisions before plan repair: when the trains leave its plan it replans every train from where it stands "
        "(for comparison)", repair=False),
    # The planner that plans within the shield's rule (the rescheduler issue's first item): every search is checked
    # against the rule on the plan's own timeline (sb3_flatland/planning/shield_rule.py).
    "pp_decisions_admissible": _pp_decisions_entry(
        "pp_decisions_admissible",
        "pp_decisions planning only moves the shield admits (with --shield: each search is checked against the "
        "shield's rule on the plan's timeline and searched again where a move would be masked)", shield_rule=True),
    # The planner that tries again, after each arrival, the trains its plan gave up before they departed (the
    # rescheduler issue's second item: a plan made from a state it did not make cancels many).
    "pp_decisions_retry": _pp_decisions_entry(
        "pp_decisions_retry",
        "pp_decisions that fits the trains its plan gave up before they departed again, around the plan, after each "
        "arrival", retry_cancelled=True),
    # The planner that tells the shield what it will do (the rescheduler issue's first item, at scale): which trains
    # it moves now and that its routes bind, so the Deviates it will not take and the trains it holds claim no track.
    "pp_decisions_told": _pp_decisions_entry(
        "pp_decisions_told",
        "pp_decisions telling the shield which trains it moves at each timestep and which branch each takes (with "
        "--shield: only the plan's own moves claim track)", tell_shield=True),
    # The rescheduler (the rescheduler issue's second item): pp_decisions_told that plans the trains on the map from
    # any state leaders first, lets a train without a path hold its cell only for a while against them, and fits the
    # trains it gave up again after arrivals.
    "rescheduler": _pp_decisions_entry(
        "rescheduler",
        "pp_decisions_told planning from any state: the trains on the map leaders first (a train standing on "
        "another's route ahead before it), one without a path holding its cell only for a while against them, and "
        "the trains given up fitted again after each arrival", **RESCHEDULER_OPTIONS),
    "forecast_rule": ControllerEntry(
        ForecastRuleController, "each train follows its earliest conflict-free path around the forecast of the "
        "others (released, moved or held by it; the forecast's timing read by a rule)",
        functools.partial(ForecastRuleController, _DISPATCH, name="forecast_rule_dispatcher"),
        functools.partial(ForecastRuleController, _ROUTING, name="forecast_rule_router"), labels=True),
    "maze": ControllerEntry(_maze,
                            "the shipped learned agent: an MLP per layer reading the paper's observation and the "
                            "rescheduler's plan (run beside it) decides each move, fitted to the rescheduler "
                            "(sb3_flatland/models/, make maze): run it with --shield"),
    "maze_paper": ControllerEntry(maze_paper_controller,
                                  "the paper's Maze-Flatland agent: learned MADS dispatcher + learned MAPF router on "
                                  "the paper's observations (sb3_flatland/models/, behavioural cloning + DAgger of "
                                  "pp_decisions; make maze_paper)"),
    SHIPPED_JUDGE: ControllerEntry(
        _pair(_shipped_judge, GreedyRouter, SHIPPED_JUDGE),
        "the shipped learned dispatcher (a judge of whether a release pays, trained and tuned per train count on "
        "shielded roll-outs; sb3_flatland/models/) + GreedyRouter: run it with --shield", _shipped_judge),
}.items():
    register_controller(_name, _entry)


def controller_names() -> list[str]:
    """The registered names."""
    return list(REGISTRY)


def partner_names(kind: DecisionKind) -> list[str]:
    """The names that can stand for one layer of ``kind``."""
    return [name for name, entry in REGISTRY.items() if entry.part(kind) is not None]


def expert_names() -> list[str]:
    """The names that can label imitation data."""
    return [name for name, entry in REGISTRY.items() if entry.labels]


def descriptions() -> dict[str, str]:
    """Name -> one-line description."""
    return {name: entry.description for name, entry in REGISTRY.items()}


def _is_model_file(text: str) -> bool:
    return Path(text).exists() or Path(text).with_suffix(".zip").exists() or text.endswith(".zip")


def _build_part(part: Any, kind: DecisionKind, text: str) -> Controller:
    if isinstance(part, Guarded):
        if kind != DecisionKind.DISPATCH:
            raise UnknownNameError(f"{text!r}: only a dispatcher can be guarded ({GUARD_PREFIX}DISPATCHER)")
        return GuardedDispatcher(_build_part(part.inner, kind, text))
    entry = REGISTRY.get(part.text)
    if entry is not None and entry.part(kind) is not None:
        return entry.part(kind)()
    if part.is_judge_file:
        if kind != DecisionKind.DISPATCH:
            raise UnknownNameError(f"{text!r}: a judge ({JUDGE_SUFFIX}) answers dispatch decisions only")
        return JudgeDispatcher.load(part.text)
    if _is_model_file(part.text):
        # A joint (timestep-view) model can serve as either layer alone, the other left to a heuristic.
        view = "routing" if kind == DecisionKind.ROUTING else "dispatch"
        return PolicyController.load(part.text, view=(view, "timestep"), kinds=frozenset({kind}))
    raise UnknownNameError(f"unknown {kind.name.lower()} partner {part.text!r}: not one of "
                           f"{', '.join(partner_names(kind))} and not a model file")


def resolve_partner(partner: Any, kind: DecisionKind) -> Controller:
    """A controller for decisions of ``kind``: a :class:`Controller`, or a part of the spec grammar (a partner name,
    a saved model path, ``guarded:PART`` for a dispatcher within the conflict-aware dispatch guard).

    :raises UnknownNameError: for an unknown name that is not a file either.
    :raises PartnerModelError: for a model of the wrong view, or a controller that does not answer ``kind``.
    :raises TypeError: for anything else.
    """
    if isinstance(partner, Controller):
        controller = partner
    elif isinstance(partner, (str, Path)):
        text = str(partner)
        controller = _build_part(parse_spec(text) if text.startswith(GUARD_PREFIX) else Named(text), kind, text)
    else:
        raise TypeError(f"partner must be a name, a Controller or a model path, not {type(partner).__name__}")
    if kind not in controller.kinds:
        raise PartnerModelError(f"partner {controller!r} cannot answer {kind.name.lower()} decisions")
    return controller


def hierarchical(parts: dict[DecisionKind, Any], name: Optional[str] = None) -> HierarchicalController:
    """One controller of a part per layer, each a :class:`Controller` or a part spec (:func:`resolve_partner`)."""
    return HierarchicalController(resolve_partner(parts[DecisionKind.DISPATCH], DecisionKind.DISPATCH),
                                  resolve_partner(parts[DecisionKind.ROUTING], DecisionKind.ROUTING), name=name)


def _build(spec: Spec, text: str) -> Controller:
    if isinstance(spec, Search):
        sims = DEFAULT_SIMULATIONS if spec.simulations is None else spec.simulations
        depth = DEFAULT_DEPTH if spec.depth is None else spec.depth
        confident = DEFAULT_CONFIDENT if spec.confident is None else spec.confident
        MCTSConfig(n_simulations=sims, depth=depth)  # a bad budget fails before the base is loaded
        if not 0.0 < confident <= 1.0:
            raise MCTSConfigError(f"{text!r}: CONFIDENT={confident:g} must be a probability in (0, 1]")
        return MCTSController(_build(spec.base, text), sims, depth, name=text, confident=confident)
    if isinstance(spec, Perturbed):
        return PerturbedController(_build(spec.base, text), spec.epsilon, spec.mode or "flip", spec.layers or "both",
                                   spec.kinds or KINDS, name=text)
    if isinstance(spec, Pair):
        return HierarchicalController(_build_part(spec.dispatcher, DecisionKind.DISPATCH, text),
                                      _build_part(spec.router, DecisionKind.ROUTING, text), name=text)
    entry = REGISTRY.get(spec.text)
    if entry is not None:
        return entry.build()
    if spec.is_judge_file:
        raise UnknownNameError(f"{text!r} is a judge, a dispatcher: name its router too, {text}+ROUTER")
    if spec.is_model_file:
        return PolicyController.load(spec.text, view=("monolithic", "timestep"), name=spec.text)
    raise UnknownNameError(
        f"unknown controller {spec.text!r}; known: {', '.join(REGISTRY)}, DISPATCHER+ROUTER, mcts(SIMS,DEPTH):SPEC, "
        "perturbed(EPS):SPEC, or a monolithic or timestep model .zip"
    )


def make_controller(spec: str) -> Controller:
    """Build a controller from its spec (the grammar of :mod:`sb3_flatland.specs`): a registered name;
    ``mcts(SIMS,DEPTH[,CONFIDENT]):SPEC`` (:mod:`sb3_flatland.controllers.mcts`); ``perturbed(EPS...):SPEC``
    (:mod:`sb3_flatland.controllers.perturbed`); ``DISPATCHER+ROUTER`` where each part is a partner name or the path
    of a trained model of that layer (e.g. ``conflict_aware+logs/maskable_ppo/routing_1/best_model.zip``; a joint
    model of the timestep view may stand for either part); or the path of a trained model of the monolithic or the
    timestep view.

    :raises UnknownNameError: for an unknown name or a malformed spec.
    :raises PartnerModelError: for a model file of the wrong view.
    :raises MCTSConfigError: for an MCTS budget or depth <= 0, or a CONFIDENT outside (0, 1].
    """
    return _build(parse_spec(spec), spec)


def make_expert(spec: str) -> Controller:
    """An expert: a registered name that labels (:func:`expert_names`), or the MCTS planner as expert,
    ``mcts(SIMS,DEPTH):SPEC``, searching every decision with the controller SPEC as prior and roll-out policy.

    :raises UnknownNameError: for any other spec.
    """
    check_expert(spec)
    return make_controller(spec)


def check_expert(spec: str) -> None:
    """Refuse a spec that cannot label.

    :raises UnknownNameError: for a spec that is neither a labelling name nor an ``mcts(...)`` search.
    """
    tree = parse_spec(spec) if isinstance(spec, str) else None
    if isinstance(tree, Search) or (isinstance(tree, Named) and tree.text in expert_names()):
        return
    raise UnknownNameError(f"unknown expert {spec!r}; known: {', '.join(expert_names())}, or mcts(SIMS,DEPTH):CONTROLLER")
