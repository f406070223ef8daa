"""A dispatch guard: the conflict-aware rule as a safety mask over another dispatcher.

``GuardedDispatcher(inner)`` lets ``inner`` (e.g. the learned MADS policy) decide among the actions the
rule allows: where :class:`~sb3_flatland.controllers.conflict_aware.ConflictAwareDispatcher` would hold a
train back (one of its two candidate paths meets an active train head-on at overlapping times), Dispatch is
masked out of the decision ``inner`` sees; ``inner`` still chooses *when* among the allowed moments a train
leaves, which is what the planner decides and the rule cannot. The rule is then applied once more in handle
order, counting the trains ``inner`` dispatched earlier in the same timestep as active.

Measured with and without in ``results/maze.md`` (the learned dispatcher without the guard dispatches into
conflicts the expert's plan would have avoided, and the learned router cannot resolve them).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction
from sb3_flatland.sim.simulator import Simulator

#: Attribute of a dispatch model (saved in its zip): True when it was trained within the guard, so runs within it.
DISPATCH_GUARD_ATTR = "sb3_flatland_dispatch_guard"
#: Spec prefix of a guarded dispatcher part: ``guarded:PART`` (e.g. ``guarded:sb3_flatland/models/maze_dispatch.zip+ROUTER``).
GUARD_PREFIX = "guarded:"


def guard_decisions(sim: Simulator, decisions: Sequence[Decision], rule: ConflictAwareDispatcher,
                    hits: dict | None = None) -> list[Decision]:
    """``decisions`` with Dispatch masked out where ``rule`` holds the train back (Wait stays allowed); ``hits``:
    the rule's :meth:`~ConflictAwareDispatcher.map_hits` of this timestep, if already computed."""
    ok = rule.allowed(sim, [d.handle for d in decisions], hits)
    out = []
    for d, allowed in zip(decisions, ok):
        if not allowed and d.mask[DispatchAction.DISPATCH]:
            mask = d.mask.copy()
            mask[DispatchAction.DISPATCH] = False
            d = replace(d, mask=mask)
        out.append(d)
    return out


class GuardedDispatcher(Controller):
    """``inner`` dispatching within the conflict-aware rule (see the module docstring).

    :param inner: a dispatcher (a :class:`Controller` answering dispatch decisions).
    """

    kinds = frozenset({DecisionKind.DISPATCH})

    def __init__(self, inner: Controller, name: str | None = None) -> None:
        if DecisionKind.DISPATCH not in inner.kinds:
            raise TypeError(f"{inner!r} cannot answer dispatch decisions")
        self.inner = inner
        self.rule = ConflictAwareDispatcher()
        self.name = name or f"{GUARD_PREFIX}{inner.name}"

    def __repr__(self) -> str:
        return f"GuardedDispatcher({self.inner!r})"

    @property
    def stateless(self) -> bool:
        return self.inner.stateless

    def reset(self, sim: Simulator) -> None:
        self.inner.reset(sim)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        hits = self.rule.map_hits(sim, [d.handle for d in decisions])  # the mask and the gate share them
        guarded = guard_decisions(sim, decisions, self.rule, hits)
        wanted = self.inner.act(sim, guarded)
        for d in guarded:
            if not d.mask[wanted[d.handle]]:
                wanted[d.handle] = int(np.flatnonzero(d.mask)[0])  # a dispatcher that ignores masks
        return self.rule.gate(sim, wanted, hits)
