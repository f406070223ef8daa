"""The shield: interlocking under every controller, so that no single move sends a train head-on into a track an
oncoming train will use.

A train that moves (Dispatch, Planned or Deviate) runs without being asked again until its next *hold*: the next
state of the simulator's decision set along its route (:mod:`sb3_flatland.sim.decision_sets`). That run is the
move's *stretch*. Once on it, the train can be held again only at its end, standing there facing onward. So a
move is unsafe when another train is already committed to running the other way over the same single track the
mover's stretch enters: both would be on it, heading for each other, with no decision left to stop either before
they meet. Neither can reverse; on single track that is a deadlock, and at density it cuts the network.

Everything is in *directed cell edges* (``from_cell * n_cells + to_cell``, the move from one cell into the next):
running "the other way" over an edge is running over its reverse. A train's *route* is the path it will follow
from where it stands: the one its controller intends where the controller says (:attr:`Shield.route_source`, e.g.
a planner's non-shortest route), else the simulator's shortest path (after a Deviate, the shortest path from the
other branch). Its *commitment* is what it will run over before it can be held: its stretch, or only the edge out
of its cell while it stands at a hold (it is asked there before it moves on).

Two routes *oppose* along a run of consecutive edges of one that are the reversed edges of the other in reverse
order: a stretch of track the two trains would cross in opposite directions, with nowhere on it to pass (where
the routes part, at a passing loop or double track, the run ends). The rule, each timestep with pending
decisions: a move of train ``R`` is masked when some other train ``B`` is committed to a run where the two routes
oppose and ``R``'s stretch enters the same run. Where the routes oppose only further on, neither is committed
there yet, and whoever is first to commit keeps the other out.

The pending moves are served in one priority order: **trains that were allowed a move at their previous decision
and held anyway go last; before them, trains on the map, then trains waiting to depart; each group in handle
order**. A move allowed to a train counts as that train's commitment for the trains served after it (both options
of a decision point, when both are allowed), so of two trains asking for the same track in the same timestep
exactly one gets it; and a train that is let go first and holds (its controller wants the other one through
first) yields the track at the next timestep instead of keeping it. Stop and Wait are never masked, so a decision
always keeps an allowed action.

What the rule cannot prevent is counted, not hidden: circular waits through a full passing place, and trains
that wait for each other because their routes run the whole way along each other's (two trains that must pass
on a line with no passing place: only a Deviate can resolve that). The episode metrics count the decisions the
shield left with no move (``n_shield_holds``) and the trains left on the map at the end (``n_in_transit``, "stuck").

Cost: one set intersection per move (its route's reversed edges against every commitment of the timestep), then
a walk along the opposing runs with each train met; the commitments are rebuilt once per timestep with decisions
from per-map caches of every route. Linear in the trains and their route lengths, never every path against every
path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Collection, Optional, Sequence

if TYPE_CHECKING:  # pragma: no cover
    from sb3_flatland.sim.simulator import Simulator

#: What a controller tells the shield about a train's route: ``(states, k)`` with ``states[k]`` the state the
#: train stands in (off the map: its start state) and ``states[k:]`` the states it will run through, or None.
IntendedRoute = Optional[tuple[Sequence[int], int]]


class Route:
    """A route as directed cell edges, with what the shield asks of it (immutable, cached).

    :ivar edges: tuple of int, the route's edges in order (``from_cell * n_cells + to_cell``).
    :ivar rev: tuple of int, each edge reversed, in the same order.
    :ivar edge_set: frozenset of ``edges``.
    :ivar rev_set: frozenset of ``rev``.
    :ivar index: dict edge -> its first position in ``edges``.
    :ivar stretch: tuple of int, the edges run over by a move from the route's first state: up to and including
        the edge out of the first hold after it (standing at the hold facing onward), all of them if none.
    :ivar standing: the edge out of the first state (what a train standing there faces), or nothing at the end.
    """

    __slots__ = ("edges", "rev", "edge_set", "rev_set", "index", "stretch", "standing")

    def __init__(self, cells: Sequence[int], holds: Sequence[bool], n_cells: int) -> None:
        edges = tuple(a * n_cells + b for a, b in zip(cells[:-1], cells[1:]))
        k = next((i for i in range(1, len(edges)) if holds[i]), len(edges) - 1)
        self.edges = edges
        self.rev = tuple(b * n_cells + a for a, b in zip(cells[:-1], cells[1:]))
        self.edge_set = frozenset(edges)
        self.rev_set = frozenset(self.rev)
        self.index: dict[int, int] = {}
        for i, e in enumerate(edges):
            self.index.setdefault(e, i)
        self.stretch = edges[: k + 1]
        self.standing = edges[:1]


def head_on(mover: Route, n_mover: int, other: Route, n_other: int) -> bool:
    """Whether the first ``n_mover`` edges of ``mover`` and the first ``n_other`` edges of ``other`` lie on one run
    along which the two routes oppose (see the module docstring).

    Along a run the position on ``mover`` rises while the one on ``other`` falls, so a run the mover enters reaches
    ``other``'s commitment exactly when its far end (where ``other``'s position is lowest) lies within it.
    """
    rev, at, theirs = mover.rev, other.index, other.edges
    last = len(rev) - 1
    i = 0
    while i < n_mover:
        j = at.get(rev[i])
        if j is not None:
            while i < last and j > 0 and rev[i + 1] == theirs[j - 1]:
                i += 1
                j -= 1
            if j < n_other:
                return True
        i += 1
    return False


class Shield:
    """The interlocking rule of one :class:`~sb3_flatland.sim.simulator.Simulator` (see the module docstring).

    :param sim: the simulator it guards; its rail graph, distance tables and decision set are read, not copied.

    :ivar route_source: optional ``(handle, state) -> IntendedRoute``: the route a controller intends for a
        train (a planner sets it on reset); None, or an answer of None, means the simulator's shortest path.
    """

    def __init__(self, sim: "Simulator") -> None:
        self.sim = sim
        self.n_cells = sim.graph.height * sim.graph.width
        self._is_hold = sim._is_decision_list  # the decision set's states, as the simulator's loop reads them
        self._routes: dict[int, Route] = {}  # target row * n_states + state -> the planned route from there
        self._deviations: dict[int, Route] = {}  # the same key -> the route through the alternative exit
        self._intended: dict[tuple[int, int], tuple[Sequence[int], Route]] = {}  # (id(states), k) -> route
        self.route_source: Optional[Callable[[int, int], IntendedRoute]] = None

    # ---------------------------------------------------------------- routes
    def _build(self, states: Sequence[int]) -> Route:
        return Route([s >> 2 for s in states], [self._is_hold[s] for s in states], self.n_cells)

    def route(self, handle: int, state: int) -> Route:
        """The planned (shortest) route of train ``handle`` from ``state`` (cached per target and state)."""
        sim = self.sim
        key = sim._offset_list[handle] + state
        r = self._routes.get(key)
        if r is None:
            r = self._routes[key] = self._build(sim.graph.follow(state, sim.tables[handle]))
        return r

    def deviation(self, handle: int, state: int) -> Route:
        """The route of train ``handle`` at decision point ``state`` through its alternative exit (Deviate)."""
        sim = self.sim
        key = sim._offset_list[handle] + state
        r = self._deviations.get(key)
        if r is None:
            alt = int(sim.alt_next[sim.target_index[handle], state])
            r = self._deviations[key] = self._build([state] + sim.graph.follow(alt, sim.tables[handle]))
        return r

    def intended(self, handle: int, state: int) -> Optional[Route]:
        """The route :attr:`route_source` gives train ``handle`` standing in ``state`` (None: it gives none)."""
        got = self.route_source(handle, state) if self.route_source is not None else None
        if got is None:
            return None
        states, k = got
        key = (id(states), k)
        hit = self._intended.get(key)
        if hit is None or hit[0] is not states:
            if len(self._intended) > 1 << 14:  # paths replaced by replanning leave entries behind
                self._intended.clear()
            hit = self._intended[key] = (states, self._build(states[k:]))
        return hit[1]

    def _options(self, handle: int, state: int, has_alt: bool) -> list[Route]:
        """The routes of a decision's moves: Planned (or Dispatch), then Deviate when there is one."""
        planned = self.route(handle, state)
        options = [planned, self.deviation(handle, state)] if has_alt else [planned]
        mine = self.intended(handle, state)
        if mine is not None:
            for i, r in enumerate(options):  # the intended route replaces the option it starts with
                if r.edges[:1] == mine.edges[:1]:
                    options[i] = mine
                    break
        return options

    # ------------------------------------------------------------------ rule
    def allowed(self, positions: Sequence[int], asked: Sequence[tuple[int, bool, bool]],
                declined: Collection[int] = ()) -> list[tuple[bool, bool]]:
        """Which moves of this timestep's decisions the rule allows.

        :param positions: each train's state id, -1 off the map (list of int ``[n]``).
        :param asked: the pending decisions as ``(handle, dispatch?, has Deviate?)``, in handle order.
        :param declined: trains that were allowed a move at their previous decision and held anyway (served last).
        :return: per entry of ``asked``: ``(Dispatch or Planned allowed, Deviate allowed)``; Wait and Stop always are.
        """
        # Every train on the map is committed to its stretch, or stands at a hold facing onward; those asked now
        # stand until they are served. In plain Python over the trains (at 80 of them each numpy call costs more).
        is_hold, offset, cache = self._is_hold, self.sim._offset_list, self._routes
        sourced = self.route_source is not None
        asked_now = {h for h, _, _ in asked}
        keys: set[int] = set()  # every committed edge
        commits: list[tuple[int, Route, int]] = []  # (train, its route, how many of its first edges it is committed to)
        for h, s in enumerate(positions):
            if s < 0:
                continue
            r = (sourced and self.intended(h, s)) or cache.get(offset[h] + s) or self.route(h, s)
            n = len(r.standing) if (is_hold[s] or h in asked_now) else len(r.stretch)
            keys.update(r.edges[:n])
            commits.append((h, r, n))

        start = self.sim._start_list
        owner: dict[int, list[tuple[int, Route, int]]] = {}  # edge -> commitments holding it, built when first needed
        memo: dict[int, tuple[int, bool]] = {}  # id of a dispatch route -> (grants so far, its answer then)
        n_granted = 0
        order = sorted(range(len(asked)), key=lambda i: (asked[i][0] in declined, asked[i][1], asked[i][0]))
        out: list[tuple[bool, bool]] = [(True, True)] * len(asked)
        for i in order:
            h, dispatch, has_alt = asked[i]
            s = start[h] if dispatch else positions[h]
            options = self._options(h, s, has_alt)
            ok = []
            for r in options:
                # Trains waiting at one start for one target ask the same question: answered once per grant.
                seen = memo.get(id(r))
                if seen is not None and seen[0] == n_granted:
                    ok.append(seen[1])
                    continue
                met = r.rev_set.intersection(keys)  # committed edges running the other way over r
                if met and not owner:
                    for c in commits:
                        for e in c[1].edges[: c[2]]:
                            owner.setdefault(e, []).append(c)
                good = not (met and _meets(h, r, met, owner))
                if dispatch:  # off the map: the train is committed to nothing, so the answer is its route's alone
                    memo[id(r)] = (n_granted, good)
                ok.append(good)
            out[i] = (ok[0], len(ok) > 1 and ok[1])
            granted = [r for r, good in zip(options, ok) if good]
            if granted:
                n_granted += 1
                for r in granted:
                    n = len(r.standing) if dispatch and is_hold[s] else len(r.stretch)
                    c = (h, r, n)
                    keys.update(r.edges[:n])
                    commits.append(c)
                    if owner:
                        for e in r.edges[:n]:
                            owner.setdefault(e, []).append(c)
        return out


def _meets(h: int, r: Route, met: set[int], owner: dict[int, list[tuple[int, Route, int]]]) -> bool:
    """Whether a move of train ``h`` along ``r`` meets a committed train head-on (the rule of the module docstring):
    ``met`` are the committed edges running the other way over ``r``, ``owner`` the commitments holding each edge."""
    n = len(r.stretch)
    seen: set[int] = set()
    for e in met:
        for c in owner[e]:
            b, theirs, k = c
            if b != h and id(c) not in seen:
                seen.add(id(c))
                if head_on(r, n, theirs, k):
                    return True
    return False
