"""One interface over the views' observations: build them for the pending decisions of a timestep.

The views and :class:`~sb3_flatland.controllers.policy.PolicyController` both go through these builders (each
view's is named in :data:`sb3_flatland.views.VIEWS`), so a trained model sees at inference exactly what it saw in
training.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Optional, Protocol, Sequence

import gymnasium as gym
import numpy as np

from sb3_flatland.errors import PlanLayoutError
from sb3_flatland.observations.conflict_graph import DEFAULT_HORIZON, DEFAULT_K, DEFAULT_SLOTS, ConflictGraph
from sb3_flatland.observations.mads import MadsObservation
from sb3_flatland.observations.mapf import N_FEATURES, PLAN_FEATURES, PLAN_LAYOUT, MapfObservation, mapf_space
from sb3_flatland.observations.monolithic import monolithic_space, monolithic_vectors
from sb3_flatland.sim.decisions import Decision
from sb3_flatland.sim.monolithic_actions import exit_actions
from sb3_flatland.sim.simulator import Simulator


class ViewObservation(ABC):
    """Observations of one view for one simulator (per-map caches live here).

    :ivar space: the observation space.
    """

    space: gym.Space

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim

    @abstractmethod
    def batch(self, decisions: Sequence[Decision]):
        """Stacked observations of ``decisions`` (array ``[m, ...]`` or dict of such arrays)."""

    def each(self, decisions: Sequence[Decision]) -> list:
        """One observation per decision (unstacked :meth:`batch`)."""
        b = self.batch(decisions)
        if isinstance(b, dict):
            return [{k: v[i] for k, v in b.items()} for i in range(len(decisions))]
        return list(b)


class DispatchObservation(ViewObservation):
    """MADS observations (:mod:`sb3_flatland.observations.mads`)."""

    def __init__(self, sim: Simulator, n_slots: int = 80, k: int = 2) -> None:
        super().__init__(sim)
        self.builder = MadsObservation(n_slots=n_slots, k=k)
        self.space = self.builder.space

    def batch(self, decisions):
        return self.builder.build_many(self.sim, [d.handle for d in decisions])


class PlanRows(Protocol):
    """A planner run beside a router, read as the plan's row of the MAPF ``plan`` layout
    (:data:`~sb3_flatland.observations.mapf.PLAN_FEATURES`); the controllers' layer implements it
    (:class:`~sb3_flatland.controllers.plan_beside.PlanBeside`)."""

    def reset(self, sim: Simulator) -> None:
        """A new episode on ``sim``."""

    def rows(self, decisions: Sequence[Decision]) -> np.ndarray:
        """float32 ``[m, len(PLAN_FEATURES)]`` for the routing decisions of the current timestep (asking the
        planner about them, so that its plan follows the simulator)."""


class RoutingObservation(ViewObservation):
    """MAPF observations (:mod:`sb3_flatland.observations.mapf`), float32 ``[m, 3, 53]`` (``plan`` layout:
    ``[m, 4, 53]``, row 3 the plan).

    :param plan: the planner beside the router, for the ``plan`` layout (reset here on ``sim``).
    :raises PlanLayoutError: for the ``plan`` layout without ``plan``.
    """

    def __init__(self, sim: Simulator, layout: str = "paper", plan: Optional[PlanRows] = None) -> None:
        super().__init__(sim)
        self.builder = MapfObservation(sim, layout=layout)
        self.plan = plan if layout == PLAN_LAYOUT else None
        if layout == PLAN_LAYOUT:
            if plan is None:
                raise PlanLayoutError("the MAPF plan layout reads a planner run beside the router: give "
                                      "RoutingObservation a plan (controllers/plan_beside.py)")
            plan.reset(sim)
        self.space = mapf_space(layout)

    def batch(self, decisions):
        rows = self.builder.build(np.array([d.handle for d in decisions], dtype=np.int64))
        if self.plan is None:
            return rows
        plan_row = np.zeros((len(decisions), 1, N_FEATURES), dtype=np.float32)
        if decisions:
            plan_row[:, 0, : len(PLAN_FEATURES)] = self.plan.rows(decisions)
        return np.concatenate([rows, plan_row], axis=1)


class MonolithicObservation(ViewObservation):
    """Monolithic observations (:mod:`sb3_flatland.observations.monolithic`), float32 ``[m, 66]``."""

    def __init__(self, sim: Simulator) -> None:
        super().__init__(sim)
        self.builder = MapfObservation(sim)
        self.space = monolithic_space(self.builder.space)

    def batch(self, decisions):
        handles = np.array([d.handle for d in decisions], dtype=np.int64)
        planned, alt = exit_actions(self.sim, handles)
        return monolithic_vectors(self.builder.train_vectors(handles), self.sim.train_states[handles], planned, alt)


class TimestepObservation(ViewObservation):
    """The conflict graph of a timestep (:mod:`sb3_flatland.observations.conflict_graph`): one observation for all
    of the timestep's decisions, a dict of arrays with a leading batch axis of 1."""

    def __init__(self, sim: Simulator, n_slots: int = DEFAULT_SLOTS, k: int = DEFAULT_K, horizon: int = DEFAULT_HORIZON,
                 mapf_layout: str = "look_through") -> None:
        super().__init__(sim)
        self.builder = ConflictGraph(sim, n_slots=n_slots, k=k, horizon=horizon, mapf_layout=mapf_layout)
        self.space = self.builder.space

    def one(self, decisions):
        """The graph of the timestep whose pending decisions are ``decisions`` (no batch axis)."""
        return self.builder.build(decisions)

    def batch(self, decisions):
        return {key: v[None] for key, v in self.one(decisions).items()}

    def each(self, decisions):
        raise TypeError("the timestep view has one observation per timestep, not one per decision: use batch()")
