"""Safe-interval path planning (SIPP, Phillips & Likhachev 2011) for one train over (cell, heading) states.

A search node is a state together with one *safe interval* of its cell (a maximal time window in which no
other train holds the cell, :class:`~sb3_flatland.planning.reservations.ReservationTable`) and the earliest
time the train can stand there within that window. Waiting is implicit: from a node the train may leave at
any time inside the window, so successors are generated at the earliest feasible entry time of every safe
interval of the next cell. Because earlier arrival in one interval dominates later arrival (the train can
always wait), SIPP is complete and optimal in arrival time on a time-expanded graph while expanding far fewer
nodes than space-time A*.

Trains off the map start from a *virtual off-map state*: they may wait there for as long as they like and
enter their start cell at any free time from their earliest departure on.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from typing import Optional, Sequence

from sb3_flatland.planning.paths import INF_TIME, TimedPath
from sb3_flatland.planning.reservations import ReservationTable

#: Default cap on node expansions of one search (a level-4 search needs a few hundred).
MAX_EXPANSIONS = 200_000


@dataclass(frozen=True)
class Start:
    """Where and when a train's search starts.

    :param state: off the map: the start state; on the map: the state the train stands in.
    :param time: off the map: the earliest timestep the train can stand on its start cell; on the map: now
        (the train stands in ``state`` at this time).
    :param on_map: whether the train already stands on the map.
    :param first_move: on the map only, the earliest timestep the train can stand in its next cell (later than
        ``time + 1`` while it is broken down: ``now + remaining malfunction + 1``).
    """

    state: int
    time: int
    on_map: bool = False
    first_move: int = 0


def sipp(
    start: Start,
    successors: Sequence[Sequence[int]],
    heuristic: Sequence[int],
    reservations: ReservationTable,
    deadline: int = INF_TIME,
    steps_per_cell: int = 1,
    max_expansions: int = MAX_EXPANSIONS,
    wait_early: bool = True,
    can_wait: Optional[Sequence[bool]] = None,
) -> Optional[TimedPath]:
    """Earliest-arrival path of one train around the reservations of others, or None.

    :param start: where the search starts (see :class:`Start`).
    :param successors: ``successors[s]``: the states reachable from state ``s`` in one move.
    :param heuristic: ``heuristic[s]``: cells from state ``s`` to the train's target (0 on a target state, a
        huge value where unreachable); admissible because every move covers one cell.
    :param reservations: cells held by the trains planned before (this train must hold none of them).
    :param deadline: latest acceptable arrival timestep (T_max); INF_TIME for none.
    :param steps_per_cell: timesteps the train needs to cross one cell (1 at speed 1): the shortest stay in a cell.
    :param max_expansions: give up (return None) after this many expanded nodes.
    :param wait_early: move the path's waits as early as possible, off the map where it can
        (:func:`move_waits_early`); same route and arrival.
    :param can_wait: ``can_wait[s]``: a train may stop in state ``s`` (None: everywhere). A decision-level
        simulator holds trains only in its decision states, so plans for it wait only there (and off the map) —
        and, anywhere, behind the train ahead while it holds the next cell (a queue, which Flatland enforces:
        :meth:`~sb3_flatland.planning.reservations.ReservationTable.queue_end`).
    :return: the path with the earliest arrival (ties: first found), or None if the target cannot be reached by
        ``deadline`` without conflict.
    """
    k = int(steps_per_cell)
    h = heuristic
    if h[start.state] >= INF_TIME or h[start.state] * k + start.time > deadline:
        return None
    safe = reservations.safe_intervals

    # Node arrays (index = node id): state, entry time, safe interval (lo, hi, next_from), parent.
    n_s: list[int] = []
    n_t: list[int] = []
    n_lo: list[int] = []
    n_hi: list[int] = []
    n_nf: list[int] = []
    n_par: list[int] = []
    best: dict[tuple[int, int], int] = {}
    heap: list[tuple[int, int, int]] = []

    def push(s: int, lo: int, hi: int, nf: int, t: int, parent: int) -> None:
        key = (s, lo)
        if best.get(key, INF_TIME) <= t:
            return
        best[key] = t
        nid = len(n_s)
        n_s.append(s)
        n_t.append(t)
        n_lo.append(lo)
        n_hi.append(hi)
        n_nf.append(nf)
        n_par.append(parent)
        # f = t + h; ties go to the deeper node (larger t), then to the first generated.
        heapq.heappush(heap, (t + h[s] * k, -t, nid))

    c0 = start.state >> 2
    if start.on_map:
        for lo, hi, nf in safe(c0):
            if lo <= start.time < hi:
                push(start.state, lo, hi, nf, start.time, -1)
                break
        else:
            return None  # the cell the train stands in is reserved by another train now
    else:
        hs = h[start.state] * k
        for lo, hi, nf in safe(c0):
            t = max(start.time, lo)
            if t + hs > deadline:
                break
            if t < hi:
                push(start.state, lo, hi, nf, t, -1)

    expansions = 0
    best_get = best.get
    queue_end = reservations.queue_end
    heappush, heappop = heapq.heappush, heapq.heappop
    while heap:
        _, neg_t, nid = heappop(heap)
        s = n_s[nid]
        t = -neg_t
        if best[(s, n_lo[nid])] < t:
            continue  # superseded by an earlier arrival in the same safe interval
        if h[s] == 0:
            path = _reconstruct(nid, n_s, n_t, n_par, from_off_map=not start.on_map)
            return move_waits_early(path, reservations, k, can_wait) if wait_early else path
        expansions += 1
        if expansions > max_expansions:
            return None
        hi, nf = n_hi[nid], n_nf[nid]
        t_min = t + k
        if n_par[nid] < 0 and start.on_map:
            t_min = max(t_min, start.first_move)
        # Latest time the train may stand in the next cell: while its cell is free, or at once if it cannot stop.
        queued = can_wait is not None and not can_wait[s]
        t_max = min(hi, t_min) if queued else hi
        for s2 in successors[s]:
            h2 = h[s2]
            if h2 >= INF_TIME:
                continue
            c2 = s2 >> 2
            h2k = h2 * k
            if queued:
                # Where it may not stop, a train still waits while the train ahead of it holds the next cell:
                # Flatland keeps it out of an occupied cell, no decision needed.
                q = queue_end(c2, t_min, s >> 2)
                t_max = min(hi, q) if q is not None else min(hi, t_min)
            # The train may stand in c2 from tau with t_min <= tau <= t_max (it holds c until tau, so tau <= hi)
            # and tau inside a safe interval of c2 with room for at least one timestep there.
            for lo2, hi2, nf2 in safe(c2):
                if lo2 > t_max:
                    break
                tau = t_min if t_min > lo2 else lo2
                if tau > t_max or tau >= hi2:
                    continue
                if tau + h2k > deadline:
                    break
                if tau == hi and nf == c2:
                    continue  # the next holder of c comes from c2 at tau: a head-on swap
                key = (s2, lo2)
                if best_get(key, INF_TIME) <= tau:
                    continue
                # push(), inlined: this is the innermost loop of every search.
                best[key] = tau
                n_s.append(s2)
                n_t.append(tau)
                n_lo.append(lo2)
                n_hi.append(hi2)
                n_nf.append(nf2)
                n_par.append(nid)
                heappush(heap, (tau + h2k, -tau, len(n_s) - 1))
    return None


def move_waits_early(
    path: TimedPath, reservations: ReservationTable, steps_per_cell: int = 1, can_wait: Optional[Sequence[bool]] = None
) -> TimedPath:
    """The same route and arrival with every wait moved as early in the path as the reservations allow.

    SIPP returns *an* earliest-arrival path, which often enters the map at once and then waits on it (at a
    city exit, before a single track). Waiting off the map instead holds no cell, leaving the start cells and
    station tracks to the trains planned later. One backward pass: the wait in cell ``k`` moves into cell
    ``k - 1`` as far as that cell stays free (and the move stays swap-free), then on to ``k - 2``, ...; waits
    reaching the first state of an off-map path become a later dispatch.

    :param path: a conflict-free path for ``reservations`` (not modified).
    :param steps_per_cell: the train's shortest stay in a cell.
    :param can_wait: states where the train may stop (None: all); a wait never moves into another state.
    """
    times = list(path.times)
    cells = [s >> 2 for s in path.states]
    for k in range(len(times) - 2, 0, -1):
        latest = times[k + 1] - steps_per_cell
        if latest <= times[k] or (can_wait is not None and not can_wait[path.states[k - 1]]):
            continue
        iv = reservations.interval_at(cells[k - 1], times[k - 1])
        if iv is None:
            continue
        lo, hi, nf = iv
        limit = hi - 1 if nf == cells[k] else hi  # the next holder of cell k-1 comes from cell k at hi: swap
        times[k] = max(times[k], min(latest, limit))
    if path.from_off_map and len(times) > 1:
        times[0] = max(times[0], times[1] - steps_per_cell)
    return TimedPath(list(path.states), times, path.from_off_map)


def _reconstruct(nid: int, n_s: list[int], n_t: list[int], n_par: list[int], from_off_map: bool) -> TimedPath:
    states: list[int] = []
    times: list[int] = []
    while nid >= 0:
        states.append(n_s[nid])
        times.append(n_t[nid])
        nid = n_par[nid]
    states.reverse()
    times.reverse()
    return TimedPath(states, times, from_off_map)
