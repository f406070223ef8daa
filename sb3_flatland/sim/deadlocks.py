"""Online deadlock detection.

A train is *deadlocked* when it can never move again: every cell it could enter next is occupied by a
train that is itself deadlocked. This covers the head-on meeting on a single track (each train's only
next cell holds the other), a train at a switch facing opposing trains on every branch, and the trains
queued behind them.

Flatland's motion check refuses only swaps (two trains exchanging cells); a closed chain of three or
more trains, each moving into the cell the next one leaves, advances together (e.g. a ring of track full
of trains all going the same way). So "all next cells are held by blocked trains" alone is not enough:
the deadlocked set is the greatest set in which every member's next cells are all held by members *and*
no member can reach (through "wants a cell held by") a cycle of three or more members. Computed from
the current positions only: no train in the set can ever move, whatever anyone does, because any
simultaneous move inside the set would have to be such a cycle, and members never leave. The test is
conservative: a train waiting on a cycle of trains that keeps going round (e.g. to enter a full ring)
is not reported, although it may never get in.
"""

from __future__ import annotations

from typing import Collection

import networkx as nx
import numpy as np


def find_deadlocked(
    occupant: np.ndarray, next_cells: list[list[int]], handles: list[int], known: Collection[int] = frozenset(),
) -> list[int]:
    """Handles of the deadlocked trains among ``handles``.

    :param occupant: int array ``[n_cells]``, handle of the train in each flat cell or -1.
    :param next_cells: for each train in ``handles``, the flat cells it could enter next (any exit).
    :param handles: on-map trains to examine.
    :param known: trains already found deadlocked (none of them in ``handles``). A deadlocked set stays
        deadlocked (its members never move, so its cells stay held), so a train waiting only on members
        of ``known`` and of the new set is deadlocked; passing them rather than re-examining them gives
        the same answer at a fraction of the cost once many trains are stuck.
    :return: the deadlocked handles, in the order of ``handles``.
    """
    waits = {}
    for h, cells in zip(handles, next_cells):
        holders = [int(occupant[c]) for c in cells]
        if cells and all(o >= 0 for o in holders):
            waits[h] = holders
    dead = deadlocked_among(waits, known)
    return [h for h in handles if h in dead]


def deadlocked_among(waits: dict[int, list[int]], known: Collection[int] = frozenset()) -> set[int]:
    """The deadlocked trains among those whose every next cell is held (:func:`find_deadlocked`'s core).

    :param waits: for every train examined with all its next cells held, the trains holding them.
    :param known: trains already found deadlocked (see :func:`find_deadlocked`).
    """
    blocked = dict(waits)
    # Drop every train waiting on one that can move, and then those waiting on the dropped (a worklist over
    # "waits on", linear in the waits: queues behind a moving train are long).
    waited_on_by: dict[int, list[int]] = {}
    drop = []
    for h, holders in blocked.items():
        for o in holders:
            waited_on_by.setdefault(o, []).append(h)
        if any(o not in blocked and o not in known for o in holders):
            drop.append(h)
    while drop:
        h = drop.pop()
        if h in blocked:
            del blocked[h]
            drop.extend(p for p in waited_on_by.get(h, ()) if p in blocked)
    if blocked:
        # Every member now only waits on members (or known deadlocked trains, which wait only on each other
        # and so are on no cycle with a member). Drop the members that can reach a cycle of >= 3 trains:
        # that cycle can advance as a whole, after which the others may move too.
        inner = {h: [o for o in holders if o in blocked] for h, holders in blocked.items()}
        for h in _reaching(inner, _on_long_cycles(inner)):
            del blocked[h]
    return set(blocked)


def _on_long_cycles(waits: dict[int, list[int]]) -> set[int]:
    """Members of the strongly connected components of ``waits`` (h -> trains h waits on) that contain a
    directed cycle of length >= 3: a component of >= 3 trains unless it is a tree of head-on pairs
    (every edge reciprocated and, undirected, one edge fewer than trains)."""
    out: set[int] = set()
    graph = nx.DiGraph()
    graph.add_nodes_from(waits)
    graph.add_edges_from((h, o) for h, holders in waits.items() for o in holders)
    for comp in nx.strongly_connected_components(graph):
        if len(comp) < 3:
            continue
        edges = {(h, o) for h in comp for o in waits[h] if o in comp}
        reciprocated = all((o, h) in edges for h, o in edges)
        if not reciprocated or len(edges) // 2 != len(comp) - 1:
            out.update(comp)
    return out


def _reaching(waits: dict[int, list[int]], sources: set[int]) -> set[int]:
    """Trains from which some train in ``sources`` is reachable in ``waits`` (``sources`` included)."""
    waited_on_by: dict[int, list[int]] = {h: [] for h in waits}
    for h, holders in waits.items():
        for o in holders:
            waited_on_by[o].append(h)
    seen = set(sources)
    stack = list(sources)
    while stack:
        for p in waited_on_by[stack.pop()]:
            if p not in seen:
                seen.add(p)
                stack.append(p)
    return seen
