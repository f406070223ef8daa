"""The static part of a planning instance: rail successors, per-train heuristics, departures and the deadline.

Built from a :class:`~sb3_flatland.sim.simulator.Simulator` once per episode. Successor lists and heuristic
lists are plain Python lists because the SIPP inner loop indexes them millions of times (numpy scalar
indexing is ~10x slower there); they depend only on the rail, so they are cached per :class:`RailGraph`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Optional

import numpy as np

from sb3_flatland.planning.paths import INF_TIME, TimedPath
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.planning.shield_rule import ShieldRule
from sb3_flatland.planning.sipp import MAX_EXPANSIONS, Start, sipp
from sb3_flatland.sim.rail_graph import UNREACHABLE, RailGraph
from sb3_flatland.sim.simulator import Simulator

_SUCCESSORS: "weakref.WeakKeyDictionary[RailGraph, list[list[int]]]" = weakref.WeakKeyDictionary()


def successor_lists(graph: RailGraph) -> list[list[int]]:
    """``out[s]``: states reachable from state ``s`` in one move, straight first, then left, right, back (cached)."""
    out = _SUCCESSORS.get(graph)
    if out is None:
        succ = graph.successor.tolist()
        out = []
        for s, row in enumerate(succ):
            d = s % 4
            out.append([row[e] for e in ((d, (d + 3) % 4, (d + 1) % 4, (d + 2) % 4)) if row[e] >= 0])
        _SUCCESSORS[graph] = out
    return out


@dataclass(frozen=True)
class Rescheduling:
    """How the trains standing on the map are planned from a state the plan did not make (the rescheduler).

    Prioritised planning from a dense state plans the trains in an order, and a train left without a path holds its
    cell for ever. Planned by rank, a train queued behind another is often planned first, runs "through" it, and the
    one ahead finds no path; held for ever, each failed train blocks the trains behind it, those the trains behind
    them, and one unplanned departure can leave the whole map without a path. The rescheduler instead
    (:func:`~sb3_flatland.planning.replanning.plan_on_map`):

    - plans a train standing on another's shortest route ahead before that one (:func:`~sb3_flatland.planning.
      replanning.leaders_first`; the rank among the others);
    - lets a train left without a path hold its cell for ``hold_steps`` timesteps against the other trains on the
      map (for ever against the trains still to depart), and replans only the trains whose paths cross it then.

    :param hold_steps: timesteps (> 0) a train without a path is expected to stand where it is.
    :raises ValueError: for ``hold_steps`` < 1.
    """

    hold_steps: int = 20

    def __post_init__(self) -> None:
        if int(self.hold_steps) < 1:
            raise ValueError(f"hold_steps={self.hold_steps!r} must be >= 1")


@dataclass
class PlanningProblem:
    """Everything the planners need to know about an episode, independent of the current time.

    :ivar graph: the rail graph.
    :ivar successors: see :func:`successor_lists`.
    :ivar heuristics: ``heuristics[h][s]``: cells from state ``s`` to train ``h``'s target (INF_TIME if unreachable);
        trains with the same target share one list.
    :ivar start_state: int64 ``[n]``: initial state of each train.
    :ivar earliest_entry: int64 ``[n]``: first timestep a train can stand on its start cell, ``max(ED, 1) + 1``
        (Flatland makes a train ready at step ``max(ED, 1)``; a MOVE_FORWARD puts it on the map one step later).
    :ivar steps_per_cell: int64 ``[n]``: timesteps per cell (1 at speed 1).
    :ivar deadline: T_max, the last timestep at which an arrival counts.
    :ivar can_wait: ``can_wait[s]``: trains may stop in state ``s``; None: everywhere (Flatland-level control).
        For a decision-level simulator only its decision states (see :meth:`from_simulator`).
    :ivar shield_rule: where the simulator runs shielded, the shield's rule every search is checked against
        (:mod:`~sb3_flatland.planning.shield_rule`: the plan's moves are ones the shield admits); None: not checked.
    :ivar rescheduling: how the trains on the map are planned from a state the plan did not make
        (:class:`Rescheduling`); None: in rank order, a train without a path holding its cell for ever.
    """

    graph: RailGraph
    successors: list[list[int]]
    heuristics: list[list[int]]
    start_state: np.ndarray
    earliest_entry: np.ndarray
    steps_per_cell: np.ndarray
    deadline: int
    can_wait: Optional[list[bool]] = None
    shield_rule: Optional[ShieldRule] = None
    rescheduling: Optional[Rescheduling] = None

    @property
    def n_trains(self) -> int:
        return len(self.heuristics)

    def travel_time(self, h: int) -> int:
        """Timesteps from standing on the start cell to arrival on an empty map (INF_TIME if unreachable)."""
        d = self.heuristics[h][int(self.start_state[h])]
        return INF_TIME if d >= INF_TIME else d * int(self.steps_per_cell[h])

    def slack(self, h: int) -> int:
        """Timesteps a train can lose and still arrive by the deadline (negative: infeasible even alone)."""
        return self.deadline - int(self.earliest_entry[h]) - self.travel_time(h)

    def search(
        self, h: int, start: Start, reservations: ReservationTable, deadline: Optional[int] = None,
        max_expansions: int = MAX_EXPANSIONS, wait_anywhere: bool = False,
    ) -> Optional[TimedPath]:
        """SIPP for train ``h`` from ``start`` around ``reservations`` (deadline: T_max if omitted).

        :param wait_anywhere: ignore :attr:`can_wait` (let the train stop in any state; not checked against the
            shield's rule, as such a path cannot be carried out by decisions anyway).
        """
        def run() -> Optional[TimedPath]:
            return sipp(start, self.successors, self.heuristics[h], reservations,
                        self.deadline if deadline is None else deadline, int(self.steps_per_cell[h]), max_expansions,
                        can_wait=None if wait_anywhere else self.can_wait)

        path = run()
        if self.shield_rule is None or wait_anywhere:
            return path
        return self.shield_rule.search(h, run, path, reservations)

    @classmethod
    def from_simulator(cls, sim: Simulator, wait_at_decisions_only: bool = False,
                       shield_rule: bool = True, rescheduling: Optional[Rescheduling] = None) -> "PlanningProblem":
        """The planning instance of ``sim``'s episode.

        :param wait_at_decisions_only: plan waits only in the simulator's decision states (its decision set) and
            off the map, as a decision-level simulator (:meth:`Simulator.step`) can hold a train nowhere else
            (queueing behind a train ahead is still planned anywhere: Flatland enforces it).
        :param shield_rule: with ``wait_at_decisions_only`` on a shielded simulator, check every search against the
            shield's rule (:attr:`shield_rule`); False: plan by the cells alone.
        :param rescheduling: see :attr:`rescheduling`.
        """
        graph = sim.graph
        tables: dict[int, list[int]] = {}
        heuristics = []
        for ti in sim.target_index.tolist():
            lst = tables.get(ti)
            if lst is None:
                d = sim.dist[ti].astype(np.int64)
                d[d >= UNREACHABLE] = INF_TIME
                lst = d.tolist()
                tables[ti] = lst
            heuristics.append(lst)
        return cls(
            graph=graph,
            successors=successor_lists(graph),
            heuristics=heuristics,
            start_state=sim.start_state.copy(),
            earliest_entry=np.maximum(sim.earliest_departure, 1) + 1,
            steps_per_cell=sim.steps_per_cell.copy(),
            deadline=int(sim.max_episode_steps),
            can_wait=sim.is_decision_state.tolist() if wait_at_decisions_only else None,
            shield_rule=ShieldRule(sim.shield) if (shield_rule and wait_at_decisions_only and sim.shield is not None) else None,
            rescheduling=rescheduling,
        )
