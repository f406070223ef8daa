"""What each view is, in one table: the only place that tells views apart by name.

A *view* is one way of asking the simulator's decisions of a learner: which decisions it answers (and which it
leaves to a partner), what it observes (its observation builder, :mod:`sb3_flatland.observations.builders`), how
its saved models are recognised, the gymnasium env class that serves it, the SB3 policy it trains by default and
the attributes its models carry. Everything else — the envs, :class:`~sb3_flatland.controllers.policy.PolicyController`,
the imitation loop, the SB3 run, tuning, the scripts — looks its view up in :data:`VIEWS` and reads the entry.

The env classes are named by entry point (``module:Class``, as gymnasium's registry does) and imported when first
asked for, because they sit above this layer (they drive partner controllers, which read this table).

Adding a view is one module (its env class, and its observation builder if it is new) plus one entry here; see
``docs/views.md``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable, Optional

import gymnasium as gym

from sb3_flatland.errors import UnknownNameError
from sb3_flatland.observations.builders import (DispatchObservation, MonolithicObservation, PlanRows, RoutingObservation,
                                                TimestepObservation, ViewObservation)
from sb3_flatland.observations.conflict_graph import DEFAULT_HORIZON, GRAPH_HORIZON_ATTR
from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR, PLAN_LAYOUT, mapf_space
from sb3_flatland.observations.monolithic import N_MONOLITHIC
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.simulator import Simulator

_BOTH = frozenset({DecisionKind.DISPATCH, DecisionKind.ROUTING})


@dataclass(frozen=True)
class ViewSpec:
    """One view.

    :param name: the view's name (``--view``, model files, records).
    :param kinds: the decision kinds its learner answers.
    :param observation: ``(sim, space, mapf_layout, horizon, plan) -> ViewObservation``: its builder; ``space`` (a
        saved model's observation space, or None for the defaults) fixes the slot counts; ``plan`` is the planner
        beside a router of the MAPF ``plan`` layout (:class:`~sb3_flatland.observations.builders.PlanRows`).
    :param recognises: whether an observation space is this view's (how a saved model's view is found).
    :param env: the entry point ``module:Class`` of its gymnasium env.
    :param policy: the SB3 policy it trains by default.
    :param per_decision: one observation per pending decision (False: one per timestep, all decisions at once).
    :param flatland_actions: its actions are Flatland's five, translated to decisions (the monolithic view).
    :param clonable: behavioural cloning can train it (its decisions are recorded by the imitation loop).
    :param default_partner: who answers the other layer when no partner is given (single-layer views).
    :param model_attrs: the attributes saved with its models beside the decision set: the MAPF layout of its
        observations and the conflict graph's look-ahead (``GRAPH_HORIZON_ATTR``) where they apply.
    """

    name: str
    kinds: frozenset
    observation: Callable[..., ViewObservation]
    recognises: Callable[[gym.Space], bool]
    env: str
    policy: str = "MlpPolicy"
    per_decision: bool = True
    flatland_actions: bool = False
    clonable: bool = False
    model_attrs: tuple[str, ...] = ()
    default_partner: Optional[str] = None

    @property
    def partner_kind(self) -> Optional[DecisionKind]:
        """The layer a partner answers (None: the view decides both)."""
        other = _BOTH - self.kinds
        return next(iter(other)) if other else None

    @property
    def layer(self) -> Optional[DecisionKind]:
        """The one decision kind of a single-layer view (None for a view of both layers)."""
        return next(iter(self.kinds)) if len(self.kinds) == 1 else None

    @property
    def takes_mapf_layout(self) -> bool:
        """Its observations come in a MAPF layout (:data:`~sb3_flatland.observations.mapf.MAPF_LAYOUTS`)."""
        return MAPF_LAYOUT_ATTR in self.model_attrs

    def env_class(self) -> type:
        """The gymnasium env class (imported on first use)."""
        module, _, cls = self.env.partition(":")
        return getattr(importlib.import_module(module), cls)


def _dispatch_observation(sim: Simulator, space: Optional[gym.Space] = None, mapf_layout: str = "paper",
                          horizon: int = DEFAULT_HORIZON, plan: Optional[PlanRows] = None) -> ViewObservation:
    if space is None:
        return DispatchObservation(sim)
    n_slots, k, _ = space.spaces["conflicts"].shape
    return DispatchObservation(sim, n_slots=n_slots, k=k)


def _routing_observation(sim: Simulator, space: Optional[gym.Space] = None, mapf_layout: str = "paper",
                         horizon: int = DEFAULT_HORIZON, plan: Optional[PlanRows] = None) -> ViewObservation:
    return RoutingObservation(sim, layout=mapf_layout, plan=plan)


def _monolithic_observation(sim: Simulator, space: Optional[gym.Space] = None, mapf_layout: str = "paper",
                            horizon: int = DEFAULT_HORIZON, plan: Optional[PlanRows] = None) -> ViewObservation:
    return MonolithicObservation(sim)


def _timestep_observation(sim: Simulator, space: Optional[gym.Space] = None, mapf_layout: str = "look_through",
                          horizon: int = DEFAULT_HORIZON, plan: Optional[PlanRows] = None) -> ViewObservation:
    if space is None:
        return TimestepObservation(sim, horizon=horizon, mapf_layout=mapf_layout)
    n_slots, k = space.spaces["nbr_index"].shape
    return TimestepObservation(sim, n_slots=n_slots, k=k, horizon=horizon, mapf_layout=mapf_layout)


def _is_dict_with(*keys: str) -> Callable[[gym.Space], bool]:
    return lambda space: isinstance(space, gym.spaces.Dict) and set(keys) <= set(space.spaces)


def _is_box(*shapes: tuple) -> Callable[[gym.Space], bool]:
    return lambda space: isinstance(space, gym.spaces.Box) and space.shape in shapes


#: The views by name.
VIEWS: dict[str, ViewSpec] = {
    spec.name: spec for spec in (
        ViewSpec("dispatch", frozenset({DecisionKind.DISPATCH}), _dispatch_observation,
                 _is_dict_with("global", "conflicts", "active_mask"), "sb3_flatland.envs.dispatch:DispatchView",
                 policy="MultiInputPolicy", clonable=True, default_partner="greedy"),
        ViewSpec("routing", frozenset({DecisionKind.ROUTING}), _routing_observation,
                 _is_box(mapf_space().shape, mapf_space(PLAN_LAYOUT).shape), "sb3_flatland.envs.routing:RoutingView", clonable=True, model_attrs=(MAPF_LAYOUT_ATTR,),
                 default_partner="greedy"),
        ViewSpec("monolithic", _BOTH, _monolithic_observation, _is_box((N_MONOLITHIC,)),
                 "sb3_flatland.envs.monolithic:MonolithicView", flatland_actions=True),
        ViewSpec("timestep", _BOTH, _timestep_observation, _is_dict_with("nodes", "nbr_index", "nbr_attr"),
                 "sb3_flatland.envs.timestep:TimestepView", policy="MultiInputPolicy", per_decision=False,
                 clonable=True, model_attrs=(MAPF_LAYOUT_ATTR, GRAPH_HORIZON_ATTR)),
    )
}

#: The single-layer views by the decision kind they answer (the layers of the imitation loop).
LAYER_VIEWS: dict[DecisionKind, ViewSpec] = {spec.layer: spec for spec in VIEWS.values() if spec.layer is not None}


def get_view(name: str) -> ViewSpec:
    """The view named ``name``.

    :raises UnknownNameError: naming the known views.
    """
    try:
        return VIEWS[name]
    except (KeyError, TypeError):
        raise UnknownNameError(f"unknown view {name!r}; known: {', '.join(VIEWS)}") from None


def view_of_space(space: gym.Space) -> Optional[ViewSpec]:
    """The view an observation space belongs to (None if none)."""
    return next((spec for spec in VIEWS.values() if spec.recognises(space)), None)


def layer_view(kind: DecisionKind) -> ViewSpec:
    """The single-layer view of decisions of ``kind``."""
    return LAYER_VIEWS[kind]
