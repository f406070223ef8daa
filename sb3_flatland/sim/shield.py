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

A controller may tell the shield more (:attr:`Shield.intent_source`, :attr:`Shield.binding`): which trains it
will move this timestep (the others are served last, with the trains that declined), and that its intended routes
bind (at a decision point only the intended move is allowed, so the other branch claims nothing).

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

Cost: a train's route is a suffix of a shared :class:`Track` (a planned path turned into edges once), and the
trains' routes are indexed by edge as they move (a train moving on drops the edges it passed). A move is checked
only against the trains whose route its stretch runs against and that are committed to an edge its route runs
against (set operations), then walked exactly along the runs; a train that asks again while the commitment that
masked it stands is answered from memory. It grows with the trains and how far they move, never every path
against every path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Collection, Optional, Sequence

if TYPE_CHECKING:  # pragma: no cover
    from sb3_flatland.sim.simulator import Simulator

#: What a controller tells the shield about a train's route: ``(states, k)`` with ``states[k]`` the state the
#: train stands in (off the map: its start state) and ``states[k:]`` the states it will run through, or None.
IntendedRoute = Optional[tuple[Sequence[int], int]]


class Track:
    """A path as directed cell edges, shared by the routes from each of its states (immutable, cached).

    A train moving along its planned path keeps the same track: its route from each state is the track's suffix
    (:meth:`route`), so a path is turned into edges once, not once per state.

    :param cells: flat cell index of each state of the path.
    :param holds: whether each state is a hold of the decision set.
    :param n_cells: cells of the map (edges are ``from_cell * n_cells + to_cell``).

    :ivar edges: tuple of int, the path's edges in order.
    :ivar rev: tuple of int, each edge reversed, in the same order.
    :ivar index: dict edge -> its first position in ``edges``.
    :ivar repeated: frozenset of the edges the path runs over more than once (a loop; almost always empty).
    :ivar hold_after: list of int, per state ``i``: the position of the first hold after it (``len(edges) - 1``
        if none), whose outgoing edge ends a move from ``i``.
    """

    __slots__ = ("edges", "rev", "index", "repeated", "hold_after", "_routes")

    def __init__(self, cells: Sequence[int], holds: Sequence[bool], n_cells: int) -> None:
        self.edges = tuple(a * n_cells + b for a, b in zip(cells[:-1], cells[1:]))
        self.rev = tuple(b * n_cells + a for a, b in zip(cells[:-1], cells[1:]))
        self.index: dict[int, int] = {}
        for i, e in enumerate(self.edges):
            self.index.setdefault(e, i)
        self.repeated = frozenset(e for e, i in self.index.items() if self.edges.count(e) > 1) \
            if len(self.index) < len(self.edges) else frozenset()
        n = len(self.edges)
        self.hold_after = [0] * (n + 1)
        nxt = n - 1
        for i in range(n - 1, -1, -1):
            self.hold_after[i] = nxt
            if holds[i]:
                nxt = i
        self.hold_after[n] = n - 1
        self._routes: dict[int, Route] = {}

    def route(self, start: int = 0) -> "Route":
        """The route from the track's state ``start`` on (cached)."""
        r = self._routes.get(start)
        if r is None:
            r = self._routes[start] = Route(self, start)
        return r


class Route:
    """A train's route: the suffix of a :class:`Track` from the state it stands in, with what the shield asks of it.

    :ivar track: the track it is a suffix of, from position ``start``.
    :ivar edges: tuple of int, the route's edges in order (``from_cell * n_cells + to_cell``).
    :ivar rev: tuple of int, each edge reversed, in the same order.
    :ivar stretch: tuple of int, the edges run over by a move from the route's first state: up to and including
        the edge out of the first hold after it (standing at the hold facing onward), all of them if none.
    :ivar standing: the edge out of the first state (what a train standing there faces), or nothing at the end.
    """

    __slots__ = ("track", "start", "edges", "rev", "stretch", "standing")

    def __init__(self, track: Track, start: int = 0) -> None:
        self.track, self.start = track, start
        self.edges = track.edges[start:]
        self.rev = track.rev[start:]
        self.stretch = track.edges[start: track.hold_after[start] + 1]
        self.standing = self.edges[:1]


def head_on(mover: Route, n_mover: int, other: Route, n_other: int) -> bool:
    """Whether the first ``n_mover`` edges of ``mover`` and the first ``n_other`` edges of ``other`` lie on one run
    along which the two routes oppose (see the module docstring).

    Along a run the position on ``mover`` rises while the one on ``other`` falls, so a run the mover enters reaches
    ``other``'s commitment exactly when its far end (where ``other``'s position is lowest) lies within it.
    """
    rev, track, off = mover.rev, other.track, other.start
    at, theirs = track.index, track.edges
    last = len(rev) - 1
    i = 0
    while i < n_mover:
        j = at.get(rev[i])
        if j is not None and j >= off:
            while i < last and j > off and rev[i + 1] == theirs[j - 1]:
                i += 1
                j -= 1
            if j - off < n_other:
                return True
        i += 1
    return False


class Shield:
    """The interlocking rule of one :class:`~sb3_flatland.sim.simulator.Simulator` (see the module docstring).

    :param sim: the simulator it guards; its rail graph, distance tables and decision set are read, not copied.

    :ivar route_source: optional ``(handle, state) -> IntendedRoute``: the route a controller intends for a
        train (a planner sets it on reset); None, or an answer of None, means the simulator's shortest path.
    :ivar intent_source: optional ``() -> handles``: the trains the controller will move this timestep if allowed
        (a planner sets it on reset). The others are served last, with the trains that declined their last move:
        a move granted to a train that will stand anyway would keep the track from one that moves. None: every
        train is served as if it will move.
    :ivar binding: whether the intended routes bind (a planner that follows them sets it): at a decision point
        with an intended route only its move is allowed (with Stop), so the branch the train will not take claims no
        track from the trains served after it. False: both moves are allowed where the rule admits them.
    """

    def __init__(self, sim: "Simulator") -> None:
        self.sim = sim
        self.n_cells = sim.graph.height * sim.graph.width
        self._is_hold = sim._is_decision_list  # the decision set's states, as the simulator's loop reads them
        self._routes: dict[int, Route] = {}  # target row * n_states + state -> the planned route from there
        self._on_track: dict[int, tuple[Track, int]] = {}  # the same key -> a track through it and its position
        self._deviations: dict[int, Route] = {}  # the same key -> the route through the alternative exit
        self._intended: dict[int, tuple[Sequence[int], Track]] = {}  # id(states) -> (states, their track)
        self.route_source: Optional[Callable[[int, int], IntendedRoute]] = None
        self.intent_source: Optional[Callable[[], Collection[int]]] = None
        self.binding = False
        # (id(mover route), id(committed route), edges committed) -> head_on; routes are immutable and kept in the
        # caches above, so the answer holds while both are cached (cleared with the intended routes).
        self._head_on: dict[tuple[int, int, int], bool] = {}
        # id(mover route) -> the commitment (train, route, edges committed) that masked it last: a train held at a
        # hold asks the same question every timestep, and while that commitment stands the answer is the same.
        self._blocker: dict[int, tuple[int, Route, int]] = {}
        # The routes of the trains on the map by edge: edge -> trains whose route runs over it, kept up to date
        # as they move (:meth:`_follow`); ``_followed``: train -> (track, position) it is indexed from.
        self._owners: dict[int, set[int]] = {}
        self._followed: dict[int, tuple[Track, int]] = {}

    def release(self) -> bool:
        """Forget what the controller that drove told the shield (:attr:`route_source`, :attr:`intent_source`,
        :attr:`binding`), when another takes over; whether it had told anything."""
        told = self.route_source is not None or self.intent_source is not None or self.binding
        self.route_source, self.intent_source, self.binding = None, None, False
        return told

    # ---------------------------------------------------------------- routes
    def _track(self, states: Sequence[int]) -> Track:
        return Track([s >> 2 for s in states], [self._is_hold[s] for s in states], self.n_cells)

    def route(self, handle: int, state: int) -> Route:
        """The planned (shortest) route of train ``handle`` from ``state`` (cached per target and state)."""
        sim = self.sim
        offset = sim._offset_list[handle]
        r = self._routes.get(offset + state)
        if r is None:
            on = self._on_track.get(offset + state)
            if on is None:
                # Every state on the path has its suffix as its planned route: one track serves them all.
                path = sim.graph.follow(state, sim.tables[handle])
                track = self._track(path)
                for i, s in enumerate(path):
                    self._on_track.setdefault(offset + s, (track, i))
                on = (track, 0)
            r = self._routes[offset + state] = on[0].route(on[1])
        return r

    def deviation(self, handle: int, state: int) -> Route:
        """The route of train ``handle`` at decision point ``state`` through its alternative exit (Deviate)."""
        sim = self.sim
        key = sim._offset_list[handle] + state
        r = self._deviations.get(key)
        if r is None:
            alt = int(sim.alt_next[sim.target_index[handle], state])
            r = self._deviations[key] = self._track([state] + sim.graph.follow(alt, sim.tables[handle])).route()
        return r

    def intended(self, handle: int, state: int) -> Optional[Route]:
        """The route :attr:`route_source` gives train ``handle`` standing in ``state`` (None: it gives none)."""
        got = self.route_source(handle, state) if self.route_source is not None else None
        if got is None:
            return None
        states, k = got
        hit = self._intended.get(id(states))
        if hit is None or hit[0] is not states:
            if len(self._intended) > 1 << 12:  # paths replaced by replanning leave entries behind
                self._intended.clear()
                self._head_on.clear()
                self._blocker.clear()
            hit = self._intended[id(states)] = (states, self._track(states))
        return hit[1].route(k)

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
        commits: dict[int, list[tuple[Route, int]]] = {}  # train -> (route, how many of its first edges it is committed to)
        held: dict[int, set[int]] = {}  # edge -> trains committed to it

        def hold(h: int, edges) -> None:
            for e in edges:
                on = held.get(e)
                if on is None:
                    held[e] = {h}
                else:
                    on.add(h)

        for h, s in enumerate(positions):
            if s < 0:
                continue
            r = (sourced and self.intended(h, s)) or cache.get(offset[h] + s) or self.route(h, s)
            n = len(r.standing) if (is_hold[s] or h in asked_now) else len(r.stretch)
            commits[h] = [(r, n)]
            hold(h, r.edges[:n])
        self._follow(commits)

        start = self.sim._start_list
        extra: dict[int, list[int]] = {}  # edge -> trains granted a second route (Deviate) in this call
        memo: dict[int, tuple[int, bool]] = {}  # id of a dispatch route -> (grants so far, its answer then)
        n_granted = 0
        if self.intent_source is not None:
            moving = self.intent_source()
            declined = set(declined) | {h for h, _, _ in asked if h not in moving}
        order = sorted(range(len(asked)), key=lambda i: (asked[i][0] in declined, asked[i][1], asked[i][0]))
        out: list[tuple[bool, bool]] = [(True, True)] * len(asked)
        for i in order:
            h, dispatch, has_alt = asked[i]
            s = start[h] if dispatch else positions[h]
            options = self._options(h, s, has_alt)
            ok = []
            for r in options:
                if dispatch:
                    # Off the map a train is committed to nothing, so the answer is its route's alone: trains waiting
                    # at one start for one target ask the same question, answered once per grant. (On the map the
                    # answer is the train's own: its commitment is left out of it.)
                    seen = memo.get(id(r))
                    if seen is not None and seen[0] == n_granted:
                        ok.append(seen[1])
                        continue
                    good = memo[id(r)] = (n_granted, not self._meets(h, r, commits, extra, held))
                    ok.append(good[1])
                else:
                    ok.append(not self._meets(h, r, commits, extra, held))
            if self.binding and sourced and len(ok) > 1:
                # The train runs its intended route: the other branch is not granted, so it claims no track.
                mine = self.intended(h, s)
                if any(r is mine for r in options):
                    ok = [good and r is mine for r, good in zip(options, ok)]
            out[i] = (ok[0], len(ok) > 1 and ok[1])
            granted = [r for r, good in zip(options, ok) if good]
            if granted:
                n_granted += 1
                primary = commits[h][0][0] if h in commits else None  # the route it is indexed by
                mine = commits[h] = []
                for j, r in enumerate(granted):
                    n = len(r.standing) if dispatch and is_hold[s] else len(r.stretch)
                    mine.append((r, n))
                    hold(h, r.edges[:n])
                    if dispatch and j == 0:
                        self._enter(h, r)  # followed from the next timestep on, like every train on the map
                    elif r is not primary:
                        for e in r.edges:
                            extra.setdefault(e, []).append(h)
        return out

    # ---------------------------------------------------- trains by their routes
    def _enter(self, h: int, r: Route) -> None:
        owners = self._owners
        for e in r.edges:
            on = owners.get(e)
            if on is None:
                owners[e] = {h}
            else:
                on.add(h)
        self._followed[h] = (r.track, r.start)

    def _leave(self, h: int) -> None:
        track, start = self._followed.pop(h)
        owners = self._owners
        for e in track.edges[start:]:
            owners[e].discard(h)

    def _follow(self, commits: dict[int, list[tuple["Route", int]]]) -> None:
        """Bring the index of routes by edge (:attr:`_owners`) up to the routes of the trains on the map (``commits``:
        train -> its commitments, the first on its route).

        A train that moved on along its track only drops the edges it has passed; one on another track, or put
        back (a restored snapshot), is indexed again; a train that left the map is dropped. So the index costs
        what the trains move, not what their routes hold, and it is right whatever the trains did in between.
        """
        followed, owners = self._followed, self._owners
        for h in [h for h in followed if h not in commits]:
            self._leave(h)
        for h, mine in commits.items():
            r = mine[0][0]
            was = followed.get(h)
            if was is not None:
                track, start = was
                if track is r.track and start <= r.start:
                    if start < r.start:
                        keep = track.repeated
                        for e in track.edges[start:r.start]:
                            if e not in keep:
                                owners[e].discard(h)
                        followed[h] = (track, r.start)
                    continue
                self._leave(h)
            self._enter(h, r)

    def _meets(self, h: int, r: Route, commits: dict[int, list[tuple[Route, int]]], extra: dict[int, list[int]],
               held: dict[int, set[int]]) -> bool:
        """Whether a move of train ``h`` along ``r`` meets a committed train head-on (the rule of the module
        docstring).

        Only a train can that is committed to an edge ``r`` runs against (``held``: edge -> trains committed to it)
        and whose route the move's stretch runs against (the index of routes by edge, and ``extra``: second routes
        granted in this call): set operations find those few, then each of their commitments (``commits``: train
        -> ``(route, edges committed)``) is walked exactly.
        """
        last = self._blocker.get(id(r))
        if last is not None and last[0] != h:  # h's own commitment never masks it (a route can run back over itself)
            b, theirs, k = last
            if any(c[0] is theirs and c[1] == k for c in commits.get(b, ())):
                return True
        n, owners = len(r.stretch), self._owners
        against: set[int] = set()  # trains whose route the stretch runs against
        for e in r.rev[:n]:
            o = owners.get(e)
            if o:
                against |= o
            x = extra.get(e)
            if x:
                against.update(x)
        against.discard(h)
        if not against:
            return False
        met = held.keys() & r.rev  # committed edges that r runs against
        if not met:
            return False
        memo = self._head_on
        if len(memo) > 1 << 18:
            memo.clear()
        for b in against.intersection(set().union(*[held[e] for e in met])):
            for theirs, k in commits[b]:
                key = (id(r), id(theirs), k)
                hit = memo.get(key)
                if hit is None:
                    hit = memo[key] = head_on(r, n, theirs, k)
                if hit:
                    self._blocker[id(r)] = (b, theirs, k)
                    return True
        return False
