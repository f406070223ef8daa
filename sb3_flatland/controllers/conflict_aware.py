"""The paper's MADS initialisation heuristic: hold back a train whose candidate paths show an immediate conflict."""

from __future__ import annotations

from typing import Sequence

import numpy as np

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
    stateless = True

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

    def map_hits(self, sim: Simulator, handles: Sequence[int]) -> dict[int, tuple[list, np.ndarray]]:
        """Per train of ``handles``: (its candidate paths, bool ``[n_paths]``: which of them meet a train on the map
        head-on), every train's paths checked in one pass, for :meth:`allowed` and :meth:`gate` of the same timestep
        to share (the guard asks both)."""
        handles = list(handles)
        paths = [candidate_paths(sim, h, self.k) for h in handles]
        hit = Reservations(sim).head_on([p for ps in paths for p in ps], offset=1, margin=self.margin)
        return dict(zip(handles, zip(paths, np.split(hit, np.cumsum([len(ps) for ps in paths])[:-1]))))

    def _held(self, hit: np.ndarray) -> bool:
        return bool(hit.all() if self.require_all else hit.any())

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        return self.gate(sim, {d.handle: d.or_hold(DispatchAction.DISPATCH) for d in decisions})

    def gate(self, sim: Simulator, wanted: dict[int, int], hits: dict | None = None) -> dict[int, int]:
        """``wanted`` dispatch answers (handle order) with every Dispatch this rule holds back turned into Wait;
        trains dispatched earlier in the same timestep count as active.

        :param hits: :meth:`map_hits` of this timestep covering the trains ``wanted`` dispatches (else computed).
        """
        go = sorted(h for h in wanted if wanted[h] == int(DispatchAction.DISPATCH))
        if hits is None or not set(go) <= set(hits):
            hits = self.map_hits(sim, go)
        # A path meets the trains on the map or those dispatched so far this timestep head-on if it meets either
        # (the rule is over per-train conflicts, and the dispatched are not on the map yet).
        dispatched, n_dispatched = Reservations(sim, handles=[]), 0
        actions = {h: int(a) for h, a in wanted.items()}
        for h in go:
            ps, hit = hits[h]
            if n_dispatched and not self._held(hit):
                hit = hit | dispatched.head_on(ps, offset=1, margin=self.margin)
            if self._held(hit):
                actions[h] = int(DispatchAction.WAIT)
            else:
                dispatched.add(h, ps[0], offset=1)
                n_dispatched += 1
        return {h: actions[h] for h in sorted(actions)}

    def allowed(self, sim: Simulator, handles: Sequence[int], hits: dict | None = None) -> list[bool]:
        """Per train, whether this rule lets it depart now given the trains already on the map (the dispatch
        guard's mask; :meth:`gate` then also counts the trains dispatched earlier in the same timestep).

        :param hits: :meth:`map_hits` of this timestep covering ``handles`` (else computed).
        """
        if hits is None or not set(handles) <= set(hits):
            hits = self.map_hits(sim, handles)
        return [not self._held(hits[h][1]) for h in handles]
