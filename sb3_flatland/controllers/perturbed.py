"""``perturbed(EPS[,MODE[,LAYERS[,KINDS]]]):SPEC``: a controller whose answers are sometimes not its own.

How well does a controller survive actions it did not choose? DAgger asks an expert to label the states a
student reaches, and the ablation puts an expert behind another layer's controller: in both, some actions are
not the expert's. This wrapper answers with the base controller ``SPEC`` and replaces, with probability ``EPS``,
the answer to a decision that has a choice:

- ``MODE`` ``flip`` (default): by another allowed action; ``random``: by any allowed action (the base's own
  included, so fewer answers change);
- ``LAYERS`` ``both`` (default), ``dispatch`` or ``routing``: which decisions may be replaced;
- ``KINDS`` (``+``-separated, default all): which replacements are allowed, by what they do to the base's answer:
  ``delay`` (the base moves the train, Dispatch or Planned/Deviate; the replacement holds it, Wait or Stop),
  ``go`` (the base holds the train; the replacement moves it: an unplanned departure or run) and ``deviate``
  (the other branch: Planned <-> Deviate). A decision none of whose replacements is of an allowed kind is
  answered by the base.

The replacements are drawn from a generator seeded by the episode's map (its start states and departure
times), so a (level, seed) gives the same perturbations in every process and every run.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller, FlatlandController
from sb3_flatland.errors import PerturbationError
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

MODES = ("flip", "random")
LAYERS = {"both": (DecisionKind.DISPATCH, DecisionKind.ROUTING), "dispatch": (DecisionKind.DISPATCH,),
          "routing": (DecisionKind.ROUTING,)}
KINDS = ("delay", "go", "deviate")

_MOVES = {int(DispatchAction.DISPATCH), int(RoutingAction.PLANNED), int(RoutingAction.DEVIATE)}


def replacement_kind(kind: DecisionKind, base: int, other: int) -> str | None:
    """What answering ``other`` instead of ``base`` does: ``delay``, ``go``, ``deviate``, or None (the same action)."""
    if base == other:
        return None
    if kind == DecisionKind.DISPATCH:
        return "delay" if base == DispatchAction.DISPATCH else "go"
    base_moves, other_moves = base in _MOVES, other in _MOVES
    if base_moves and other_moves:
        return "deviate"
    return "delay" if base_moves else "go"


class PerturbedController(Controller):
    """The base controller's answers, some replaced (see the module docstring).

    :param base: the controller whose answers are perturbed (a decision-level controller).
    :param epsilon: probability in [0, 1] that a decision with a choice is considered for replacement.
    :param mode: ``flip`` or ``random``.
    :param layers: ``both``, ``dispatch`` or ``routing``.
    :param kinds: the replacement kinds allowed (a subset of :data:`KINDS`).
    :param seed: mixed into each episode's generator.
    :raises PerturbationError: for an epsilon outside [0, 1], an unknown mode, layer or kind, or a Flatland-level base.
    :ivar replaced: per kind, the answers replaced since the last :meth:`reset`.
    """

    def __init__(self, base: Controller, epsilon: float, mode: str = "flip", layers: str = "both",
                 kinds: Sequence[str] = KINDS, seed: int = 0, name: str | None = None) -> None:
        if isinstance(base, FlatlandController):
            raise PerturbationError(f"{base!r} acts on Flatland actions; perturbed() needs a decision-level base controller")
        if not 0.0 <= float(epsilon) <= 1.0:
            raise PerturbationError(f"perturbed: epsilon={epsilon} must be a probability in [0, 1]")
        if mode not in MODES:
            raise PerturbationError(f"perturbed: unknown mode {mode!r}; known: {', '.join(MODES)}")
        if layers not in LAYERS:
            raise PerturbationError(f"perturbed: unknown layers {layers!r}; known: {', '.join(LAYERS)}")
        bad = [k for k in kinds if k not in KINDS]
        if bad or not kinds:
            raise PerturbationError(f"perturbed: unknown kind(s) {bad or kinds!r}; known: {', '.join(KINDS)}")
        self.base, self.epsilon, self.mode, self.layers = base, float(epsilon), mode, layers
        self.allowed = frozenset(kinds)
        self.kinds = base.kinds
        self.seed = int(seed)
        self.name = name or f"perturbed({epsilon},{mode},{layers},{'+'.join(k for k in KINDS if k in self.allowed)}):{base.name}"
        self.replaced = dict.fromkeys(KINDS, 0)
        self._rng = np.random.default_rng(self.seed)

    def reset(self, sim: Simulator) -> None:
        self.base.reset(sim)
        self.replaced = dict.fromkeys(KINDS, 0)
        # Seeded by the map, so that the same episode is perturbed alike wherever it runs.
        key = [self.seed, *np.asarray(sim.start_state, dtype=np.int64).tolist(),
               *np.asarray(sim.earliest_departure, dtype=np.int64).tolist()]
        self._rng = np.random.default_rng([abs(int(k)) for k in key])

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        answers = self.base.act(sim, decisions)
        layers = LAYERS[self.layers]
        for d in decisions:
            allowed = np.flatnonzero(d.mask)
            # One draw per decision with a choice, whatever happens next: the stream does not depend on the answers.
            if len(allowed) < 2 or self._rng.random() >= self.epsilon or d.kind not in layers:
                continue
            base = int(answers[d.handle])
            pool = [int(a) for a in allowed if self.mode == "random" or int(a) != base]
            pool = [a for a in pool if a == base or replacement_kind(d.kind, base, a) in self.allowed]
            if not pool:
                continue
            choice = int(pool[self._rng.integers(len(pool))])
            kind = replacement_kind(d.kind, base, choice)
            if kind is not None:
                self.replaced[kind] += 1
                answers[d.handle] = choice
        return answers

    def __repr__(self) -> str:
        return f"PerturbedController({self.base!r}, epsilon={self.epsilon}, mode={self.mode!r}, layers={self.layers!r})"
