"""The paper's MADS initialisation heuristic: hold back a train whose candidate paths show an immediate conflict."""

from __future__ import annotations

from typing import Sequence

from sb3_flatland.controllers.base import Controller
from sb3_flatland.sim.conflicts import Reservations, candidate_paths
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction
from sb3_flatland.sim.simulator import Simulator


class ConflictAwareDispatcher(Controller):
    """Dispatch a ready train unless its top-k paths show an immediate head-on conflict with active trains.

    A path has an *immediate conflict* when an active train's remaining planned path runs over shared
    cells in the opposite direction at overlapping times (within ``margin`` steps), i.e. the two would
    meet head-on. Trains dispatched earlier in the same timestep count as active.

    :param k: number of candidate paths per waiting train (the paper uses 2).
    :param margin: slack in timesteps when comparing occupation times (covers small delays).
    :param require_all: delay only if *every* candidate path conflicts (True), or if *any* does (False).

    Defaults (margin 0, any) were chosen by ``scripts/sweep_conflict_aware.py`` on development seeds
    100-107 of levels 1-4, disjoint from the evaluation seeds 0-49.
    """

    kinds = frozenset({DecisionKind.DISPATCH})
    name = "conflict_aware_dispatch"

    def __init__(self, k: int = 2, margin: int = 0, require_all: bool = False) -> None:
        if k < 1:
            raise ValueError(f"k={k!r} must be >= 1")
        if margin < 0:
            raise ValueError(f"margin={margin!r} must be >= 0")
        self.k = k
        self.margin = margin
        self.require_all = require_all

    def __repr__(self) -> str:
        return f"ConflictAwareDispatcher(k={self.k}, margin={self.margin}, require_all={self.require_all})"

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        reservations = Reservations(sim)
        actions = {}
        for d in decisions:
            paths = candidate_paths(sim, d.handle, self.k)
            blocked = [
                any(c.opposing and c.time_overlap for c in reservations.conflicts(p, offset=1, margin=self.margin))
                for p in paths
            ]
            hold = all(blocked) if self.require_all else any(blocked)
            if hold:
                actions[d.handle] = int(DispatchAction.WAIT)
            else:
                actions[d.handle] = int(DispatchAction.DISPATCH)
                reservations.add(d.handle, paths[0], offset=1)
        return actions
