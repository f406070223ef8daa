"""The controller-spec grammar: how a string names a controller, parsed in this one place.

A spec is one of::

    NAME                                   a named controller (sb3_flatland.registry)
    MODEL.zip                              a trained model of the monolithic or the timestep view
    DISPATCHER+ROUTER                      one part per layer, each a PART
    mcts(SIMS,DEPTH[,CONFIDENT]):SPEC      MCTS online over the base controller SPEC (mcts:SPEC: the default budget)
    perturbed(EPS[,MODE[,LAYERS[,KINDS]]]):SPEC   SPEC's answers, some replaced (KINDS joined by +)

    PART := NAME | MODEL.zip | JUDGE.judge | guarded:PART    a layer's partner; a .judge file is a judge
                                           dispatcher; guarded: (a dispatcher) runs within the guard

:func:`parse_spec` turns a spec into a tree of the node types below; :mod:`sb3_flatland.registry` builds the
controller from the tree, and anything else that needs to know what a spec is made of (the expert check of
the imitation loop, the method families of a plot) reads the tree. Names are not looked up here: whether
``NAME`` is a known controller, or a part a partner or a model file, is the registry's business.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping, Optional, Union

from sb3_flatland.errors import UnknownNameError
from sb3_flatland.sim.decisions import DecisionKind

#: Prefix of a guarded dispatcher part: ``guarded:PART`` (e.g. ``guarded:sb3_flatland/models/maze_dispatch.zip+ROUTER``).
GUARD_PREFIX = "guarded:"
#: How a saved judge's file name ends (``PATH.judge``: a judge dispatcher part, sb3_flatland.controllers.judge).
JUDGE_SUFFIX = ".judge"
#: The registered name of the shipped judge behind greedy routing (sb3_flatland.models.SHIPPED_MODELS' judge_dispatch).
SHIPPED_JUDGE = "judge"

_MCTS = re.compile(r"^mcts(?:\((-?\d+),(-?\d+)(?:,(-?[0-9.]+))?\))?:(.+)$")
_PERTURBED = re.compile(r"^perturbed\(([^,()]+)(?:,([a-z]+))?(?:,([a-z]+))?(?:,([a-z+]+))?\):(.+)$")


@dataclass(frozen=True)
class Named:
    """A name, or a model file's path: ``text`` as written."""

    text: str

    @property
    def is_model_file(self) -> bool:
        """Written as a saved model (a ``.zip`` path)."""
        return self.text.endswith(".zip")

    @property
    def is_judge_file(self) -> bool:
        """Written as a saved judge (a ``.judge`` path)."""
        return self.text.endswith(JUDGE_SUFFIX)


@dataclass(frozen=True)
class Guarded:
    """``guarded:PART``: a dispatcher part run within the conflict-aware dispatch guard."""

    inner: "Part"


@dataclass(frozen=True)
class Pair:
    """``DISPATCHER+ROUTER``."""

    dispatcher: "Part"
    router: "Part"


@dataclass(frozen=True)
class Search:
    """``mcts(SIMS,DEPTH[,CONFIDENT]):BASE``; None for a value left to the default."""

    simulations: Optional[int]
    depth: Optional[int]
    confident: Optional[float]
    base: "Spec"


@dataclass(frozen=True)
class Perturbed:
    """``perturbed(EPS[,MODE[,LAYERS[,KINDS]]]):BASE``; None for a value left to the default."""

    epsilon: float
    mode: Optional[str]
    layers: Optional[str]
    kinds: Optional[tuple[str, ...]]
    base: "Spec"


Part = Union[Named, Guarded]
Spec = Union[Named, Pair, Search, Perturbed]


def parse_part(text: str) -> Part:
    """One layer's part of a ``DISPATCHER+ROUTER`` spec (or a view's partner)."""
    if text.startswith(GUARD_PREFIX):
        return Guarded(parse_part(text[len(GUARD_PREFIX):]))
    return Named(text)


def parse_spec(text: str) -> Spec:
    """The tree of a controller spec (see the module docstring).

    :raises UnknownNameError: for a malformed ``perturbed(...)`` or an EPS that is not a number.
    :raises TypeError: for a spec that is not a string.
    """
    if not isinstance(text, str):
        raise TypeError(f"a controller spec is a string, not {type(text).__name__}")
    m = _MCTS.match(text)
    if m is not None:
        sims, depth, confident, base = m.groups()
        return Search(None if sims is None else int(sims), None if depth is None else int(depth),
                      None if confident is None else float(confident), parse_spec(base))
    if text.startswith(("perturbed(", "perturbed:")):
        m = _PERTURBED.match(text)
        if m is None:
            raise UnknownNameError(f"malformed controller {text!r}; expected perturbed(EPS[,MODE[,LAYERS[,KINDS]]]):SPEC, "
                                   "e.g. perturbed(0.02):pp_decisions or perturbed(0.05,flip,routing,deviate):pp_decisions")
        eps, mode, layers, kinds, base = m.groups()
        try:
            epsilon = float(eps)
        except ValueError:
            raise UnknownNameError(f"{text!r}: epsilon {eps!r} is not a number") from None
        return Perturbed(epsilon, mode, layers, tuple(kinds.split("+")) if kinds else None, parse_spec(base))
    if "+" in text:
        dispatcher, router = text.split("+", 1)
        return Pair(parse_part(dispatcher), parse_part(router))
    return Named(text)


def pair_text(parts: Mapping[DecisionKind, str]) -> str:
    """``DISPATCHER+ROUTER`` of one part per layer."""
    return f"{parts[DecisionKind.DISPATCH]}+{parts[DecisionKind.ROUTING]}"


def is_search_spec(text: str) -> bool:
    """Whether ``text`` is an ``mcts(...)`` spec."""
    return isinstance(text, str) and _MCTS.match(text) is not None


def leaves(spec: Spec) -> list[Named]:
    """The names and model files a spec is made of, dispatcher before router, bases below wrappers."""
    if isinstance(spec, Named):
        return [spec]
    if isinstance(spec, Guarded):
        return leaves(spec.inner)
    if isinstance(spec, Pair):
        return leaves(spec.dispatcher) + leaves(spec.router)
    return leaves(spec.base)
