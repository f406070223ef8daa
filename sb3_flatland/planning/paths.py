"""Timed paths: where a train stands when, the unit every planner and executor of this package exchanges.

Time is Flatland's step counter (``env._elapsed_steps``): "time ``t``" is the state after ``t`` env steps. A
train stands in ``states[k]`` from time ``times[k]`` until time ``times[k + 1] - 1`` and in ``states[k + 1]`` from
``times[k + 1]`` on. The last state is on the target cell: the train arrives (and leaves the map) at
``times[-1]``. A path that starts off the map is entered by a MOVE_FORWARD given in the env step from time
``times[0] - 1`` to ``times[0]`` (the *dispatch step*).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Optional, Sequence

#: "Forever" in timesteps (larger than any episode).
INF_TIME = 1 << 40


@dataclass
class TimedPath:
    """One train's planned (cell, heading) states and the timestep it enters each.

    :param states: state ids ``(row * width + col) * 4 + heading``; the last one is on the target cell.
    :param times: entry timestep of each state, strictly increasing, same length as ``states``.
    :param from_off_map: the first state is entered from off the map at ``times[0]`` (else the train
        already stands in ``states[0]`` at ``times[0]``).
    """

    states: list[int]
    times: list[int]
    from_off_map: bool

    def __post_init__(self) -> None:
        if len(self.states) != len(self.times) or not self.states:
            raise ValueError(
                f"a timed path needs as many times as states (>= 1); got {len(self.states)} states, {len(self.times)} times"
            )

    def __len__(self) -> int:
        return len(self.states)

    @property
    def arrival(self) -> int:
        """Timestep at which the train enters its target cell (and leaves the map)."""
        return self.times[-1]

    @property
    def dispatch_step(self) -> Optional[int]:
        """Time at which MOVE_FORWARD must be given to enter the map on time (None if already on the map)."""
        return self.times[0] - 1 if self.from_off_map else None

    def cells(self) -> list[int]:
        """Flat cell index ``row * width + col`` of each state."""
        return [s >> 2 for s in self.states]

    def occupancy(self) -> Iterator[tuple[int, int, int, int]]:
        """``(cell, t_in, t_out, from_cell)`` of each visit: the train holds ``cell`` during ``[t_in, t_out)``.

        ``t_out`` is the entry time of the next state; on the target cell it is ``arrival + 1`` because
        Flatland lets no other train enter a cell in the step a train arrives there. ``from_cell`` is the
        cell the train came from (-1 for the first state): needed to forbid head-on swaps.
        """
        states, times = self.states, self.times
        last = len(states) - 1
        for k, s in enumerate(states):
            t_out = times[k + 1] if k < last else times[k] + 1
            yield s >> 2, times[k], t_out, (states[k - 1] >> 2) if k > 0 else -1

    def suffix(self, k: int, now: int) -> "TimedPath":
        """The rest of the path from index ``k`` for a train standing in ``states[k]`` at time ``now``."""
        if k < 0:
            return TimedPath(list(self.states), list(self.times), self.from_off_map)
        times = list(self.times[k:])
        times[0] = min(times[0], now)
        return TimedPath(list(self.states[k:]), times, False)


def plan_score(paths: Sequence[Optional[TimedPath]], deadline: int) -> tuple[int, int]:
    """Sort key of a plan, smaller is better: (-trains arriving by ``deadline``, total arrival time).

    The total counts every planned train (late ones too), so between plans delivering as many trains the one
    that delivers them sooner wins.
    """
    on_time = sum(1 for p in paths if p is not None and p.arrival <= deadline)
    total = sum(p.arrival for p in paths if p is not None)
    return -on_time, total


def find_conflicts(paths: Sequence[Optional[TimedPath]], blocked: Sequence[tuple[int, int, int]] = ()) -> list[str]:
    """Every violation of Flatland's movement rules between the paths, described in words (empty: valid).

    Checked: two trains in one cell at one time (this includes two trains entering one cell in the same step
    and entering a cell before its occupant has left), and head-on swaps (two trains exchanging cells in one step).

    :param blocked: extra ``(cell, t_in, t_out)`` occupancies of trains without a path.
    """
    out: list[str] = []
    by_cell: dict[int, list[tuple[int, int, int, int]]] = {}
    moves: dict[tuple[int, int, int], int] = {}
    for h, p in enumerate(paths):
        if p is None:
            continue
        for c, t_in, t_out, frm in p.occupancy():
            by_cell.setdefault(c, []).append((t_in, t_out, h, frm))
            if frm >= 0:
                moves[(frm, c, t_in)] = h
    for c, t_in, t_out in blocked:
        by_cell.setdefault(c, []).append((t_in, t_out, -1, -1))
    for c, visits in by_cell.items():
        visits.sort()
        for (a_in, a_out, a, _), (b_in, b_out, b, _) in zip(visits, visits[1:]):
            if b_in < a_out:
                out.append(f"trains {a} and {b} both in cell {c}: [{a_in}, {a_out}) and [{b_in}, {b_out})")
    for (frm, to, t), h in moves.items():
        other = moves.get((to, frm, t))
        if other is not None and h < other:
            out.append(f"trains {h} and {other} swap cells {frm} and {to} at time {t}")
    return out
