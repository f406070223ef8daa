"""Online deadlock detection.

A train is *deadlocked* when it can never move again: every cell it could enter next is occupied by a
train that is itself deadlocked. This covers the head-on meeting on a single track (each train's only
next cell holds the other) and cycles of trains each waiting for the next one's cell, and the trains
queued behind them. It is the greatest fixed point of "all next cells are held by blocked trains",
computed from the current positions only: no train in the set can ever move, whatever anyone does,
because each waits on another member, and members never leave.
"""

from __future__ import annotations

import numpy as np


def find_deadlocked(occupant: np.ndarray, next_cells: list[list[int]], handles: list[int]) -> list[int]:
    """Handles of the deadlocked trains among ``handles``.

    :param occupant: int array ``[n_cells]``, handle of the train in each flat cell or -1.
    :param next_cells: for each train in ``handles``, the flat cells it could enter next (any exit).
    :param handles: on-map trains to examine.
    :return: the deadlocked handles, in the order of ``handles``.
    """
    blocked = {}
    for h, cells in zip(handles, next_cells):
        holders = [int(occupant[c]) for c in cells]
        if cells and all(o >= 0 for o in holders):
            blocked[h] = holders
    changed = True
    while changed and blocked:
        changed = False
        for h in list(blocked):
            if any(o not in blocked for o in blocked[h]):
                del blocked[h]
                changed = True
    return [h for h in handles if h in blocked]
