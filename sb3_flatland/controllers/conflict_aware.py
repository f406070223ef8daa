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

    def blocked(self, sim: Simulator, handle: int, reservations: Reservations) -> tuple[bool, list]:
        """(whether ``handle`` is held back, its candidate paths) against ``reservations``."""
        paths = candidate_paths(sim, handle, self.k)
        blocked = [
            any(c.opposing and c.time_overlap for c in reservations.conflicts(p, offset=1, margin=self.margin))
            for p in paths
        ]
        return (all(blocked) if self.require_all else any(blocked)), paths

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        return self.gate(sim, {d.handle: int(DispatchAction.DISPATCH) for d in decisions})

    def gate(self, sim: Simulator, wanted: dict[int, int]) -> dict[int, int]:
        """``wanted`` dispatch answers (handle order) with every Dispatch this rule holds back turned into Wait;
        trains dispatched earlier in the same timestep count as active."""
        reservations = Reservations(sim)
        actions = {}
        for h in sorted(wanted):
            if wanted[h] != int(DispatchAction.DISPATCH):
                actions[h] = int(wanted[h])
                continue
            hold, paths = self.blocked(sim, h, reservations)
            if hold:
                actions[h] = int(DispatchAction.WAIT)
            else:
                actions[h] = int(DispatchAction.DISPATCH)
                reservations.add(h, paths[0], offset=1)
        return actions

    def allowed(self, sim: Simulator, handles: Sequence[int]) -> list[bool]:
        """Per train, whether this rule lets it depart now given the trains already on the map (the dispatch
        guard's mask; :meth:`gate` then also counts the trains dispatched earlier in the same timestep)."""
        reservations = Reservations(sim)
        return [not self.blocked(sim, h, reservations)[0] for h in handles]
