"""Decision sets: the on-map states where the routing layer is asked (everywhere else trains follow their plan).

A decision-level simulator can hold a train only where it asks about it, so the decision set bounds what any
routing policy can carry out. Four sets, all built from the static rail once per map:

- ``"decision_points"`` — the paper's: states with more than one exit (a facing switch). A train can choose its
  branch there, and *Stop* holds it on the switch itself, blocking the switch for every other train.
- ``"signals"`` (the default) — the decision points plus *holding decisions* in the last two cells before every
  junction (a switch in either direction or a diamond crossing): single-exit states from which the train reaches
  the junction in one or two moves, like the signals protecting a junction. *Planned* lets the train run on,
  *Stop* holds it one timestep where it blocks no other route; *Deviate* is masked (there is no other branch).
  Elsewhere between two junctions a train is never asked: it queues behind the train ahead by itself (Flatland
  does not let it enter an occupied cell).
- ``"single_signals"`` — the same with a holding decision only in the last cell before each junction.
- ``"every_cell"`` — every on-map state: the finest control a decision level can have (Flatland-level control
  through decisions), for measuring what the coarser sets cost; far more decisions per episode.

Why signals: a prioritised plan executed by minimum communication (:mod:`sb3_flatland.planning.mcp`) only has
to hold a train before it enters a junction (or the map) to keep every cell's visiting order: inside a section
between junctions the order is fixed by the order in which trains entered the section, and queueing behind a
train ahead is enforced by Flatland. Where a plan may wait still matters for how many trains it fits in; with a
second holding cell per junction the decision-level planner fits in about as many as the Flatland-level one
(measured in ``results/decision_sets.md``), while ``"decision_points"`` can hold a train only on a switch.
"""

from __future__ import annotations

import weakref

import numpy as np

from sb3_flatland.errors import UnknownNameError
from sb3_flatland.sim.rail_graph import RailGraph

#: Name -> one-line description (``--decision-set`` of the scripts).
DECISION_SETS = {
    "signals": "decision points plus holding decisions (Planned/Stop) in the last two cells before every junction (default)",
    "single_signals": "decision points plus a holding decision in the last cell before every junction",
    "decision_points": "the paper's: only states with more than one exit (facing switches)",
    "every_cell": "every on-map state (Flatland-level control through decisions; for measurement)",
}
DEFAULT_DECISION_SET = "signals"

_CACHE: "weakref.WeakKeyDictionary[RailGraph, dict[str, np.ndarray]]" = weakref.WeakKeyDictionary()


def check_decision_set(name: str) -> str:
    """Return ``name`` if it is a known decision set.

    :raises UnknownNameError: naming the known sets.
    """
    if name not in DECISION_SETS:
        raise UnknownNameError(f"unknown decision set {name!r}; known: {', '.join(DECISION_SETS)}")
    return name


def decision_states(graph: RailGraph, name: str = DEFAULT_DECISION_SET) -> np.ndarray:
    """bool ``[n_states]``: the states of ``graph`` where a train on the map is asked (cached per graph).

    :raises UnknownNameError: for an unknown set name.
    """
    check_decision_set(name)
    per_graph = _CACHE.setdefault(graph, {})
    out = per_graph.get(name)
    if out is None:
        if name == "decision_points":
            out = graph.is_decision.copy()
        elif name in ("signals", "single_signals"):
            out = graph.is_decision | holding_states(graph, 2 if name == "signals" else 1)
        else:
            out = graph.valid.copy()
        out.flags.writeable = False
        per_graph[name] = out
    return out


def holding_states(graph: RailGraph, cells: int) -> np.ndarray:
    """bool ``[n_states]``: single-exit states from which a junction is reached in at most ``cells`` moves.

    :param cells: how many cells before each junction are holding states (>= 1).
    """
    if cells < 1:
        raise ValueError(f"cells={cells!r} must be >= 1")
    succ = graph.single_next
    out = graph.before_junction.copy()
    for _ in range(cells - 1):
        out = out | ((succ >= 0) & out[np.maximum(succ, 0)])
    return out


#: Attribute of a model that names the decision set it was trained under (saved in the model's zip by SB3).
DECISION_SET_ATTR = "sb3_flatland_decision_set"
#: The decision set of models saved before decision sets existed.
LEGACY_DECISION_SET = "decision_points"
