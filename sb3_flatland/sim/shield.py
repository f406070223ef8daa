"""The shield: interlocking under every controller, so that no single move sends a train head-on into a track an
oncoming train will use.

A train that moves (Dispatch, Planned or Deviate) runs without being asked again until its next *hold*: the next
state of the simulator's decision set along its route (:mod:`sb3_flatland.sim.decision_sets`). That run is the
move's *stretch*. Once on it, the train can be held again only at its end, standing there facing onward. So a
move is unsafe when another train is already committed to running the other way over the mover's route, and the
mover's stretch runs the other way over that train's route: both would be on the shared track, heading for each
other, with no decision left to stop either before they meet. Neither can reverse; on single track that is a
deadlock, and at density it cuts the network.

Everything is in *directed cell edges* (``from_cell * n_cells + to_cell``, the move from one cell into the next):
running "the other way" over an edge is running over its reverse. A train's *route* is its planned path from
where it stands (the simulator's shortest path; after a Deviate, the shortest path from the other branch), and
its *commitment* is what it will run over before it can be held: its stretch, or only the edge out of its cell
while it stands at a hold (it is asked there before it moves on).

The rule, each timestep with pending decisions: a move of train ``R`` with route ``P`` and stretch ``S`` is
masked when some other train ``B`` has

- an edge of its commitment whose reverse is on ``P`` (``B`` will run towards ``R`` over ``R``'s route before it
  can be held), and
- ``P``'s stretch has an edge whose reverse is on ``B``'s route (``R`` will run towards ``B`` over ``B``'s route
  before it can be held).

The pending moves are served in one priority order, **trains on the map first, then trains waiting to depart,
each in handle order**; a move allowed to a train counts as that train's commitment for the trains served after
it (both options of a decision point, when both are allowed), so of two trains asking for the same track in the
same timestep exactly one gets it. Stop and Wait are never masked, so a decision always keeps an allowed action.

What the rule cannot prevent is counted, not hidden: circular waits through a full passing place, and trains
that wait for each other because their routes run the whole way along each other's (two trains that must pass
on a line with no passing place: only a Deviate can resolve that). The episode metrics count the decisions the
shield left with no move (``n_shield_holds``) and the trains left on the map at the end (``n_in_transit``, "stuck").

Cost: one set intersection per move (its route's reversed edges against every commitment of the timestep), then
a few set look-ups per train met; the commitments are rebuilt once per timestep with decisions from per-map caches
of every route. Linear in the trains and their route lengths, never every path against every path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

if TYPE_CHECKING:  # pragma: no cover
    from sb3_flatland.sim.simulator import Simulator


class Route:
    """A route as directed cell edges, with what the shield asks of it (immutable, cached per map).

    :ivar edges: tuple of int, the route's edges in order (``from_cell * n_cells + to_cell``).
    :ivar edge_set: frozenset of ``edges``.
    :ivar rev_set: frozenset of the reversed edges.
    :ivar stretch: tuple of int, the edges run over by a move from the route's first state: up to and including
        the edge out of the first hold after it (standing at the hold facing onward), all of them if none.
    :ivar stretch_rev: frozenset of the reversed ``stretch``.
    :ivar standing: the edge out of the first state (what a train standing there faces), or nothing at the end.
    """

    __slots__ = ("edges", "edge_set", "rev_set", "stretch", "stretch_rev", "standing")

    def __init__(self, cells: Sequence[int], holds: Sequence[bool], n_cells: int) -> None:
        edges = tuple(a * n_cells + b for a, b in zip(cells[:-1], cells[1:]))
        rev = [b * n_cells + a for a, b in zip(cells[:-1], cells[1:])]
        k = next((i for i in range(1, len(edges)) if holds[i]), len(edges) - 1)
        self.edges = edges
        self.edge_set = frozenset(edges)
        self.rev_set = frozenset(rev)
        self.stretch = edges[: k + 1]
        self.stretch_rev = frozenset(rev[: k + 1])
        self.standing = edges[:1]


class Shield:
    """The interlocking rule of one :class:`~sb3_flatland.sim.simulator.Simulator` (see the module docstring).

    :param sim: the simulator it guards; its rail graph, distance tables and decision set are read, not copied.
    """

    def __init__(self, sim: "Simulator") -> None:
        self.sim = sim
        self.n_cells = sim.graph.height * sim.graph.width
        self._is_hold = sim._is_decision_list  # the decision set's states, as the simulator's loop reads them
        self._routes: dict[int, Route] = {}  # target row * n_states + state -> the planned route from there
        self._deviations: dict[int, Route] = {}  # the same key -> the route through the alternative exit

    # ---------------------------------------------------------------- routes
    def route(self, handle: int, state: int) -> Route:
        """The planned route of train ``handle`` from ``state`` (cached per target and state)."""
        sim = self.sim
        key = sim._offset_list[handle] + state
        r = self._routes.get(key)
        if r is None:
            path = sim.graph.follow(state, sim.tables[handle])
            r = self._routes[key] = Route([s >> 2 for s in path], [self._is_hold[s] for s in path], self.n_cells)
        return r

    def deviation(self, handle: int, state: int) -> Route:
        """The route of train ``handle`` at decision point ``state`` through its alternative exit (Deviate)."""
        sim = self.sim
        key = sim._offset_list[handle] + state
        r = self._deviations.get(key)
        if r is None:
            alt = int(sim.alt_next[sim.target_index[handle], state])
            path = [state] + sim.graph.follow(alt, sim.tables[handle])
            r = self._deviations[key] = Route([s >> 2 for s in path], [self._is_hold[s] for s in path], self.n_cells)
        return r

    # ------------------------------------------------------------------ rule
    def allowed(self, positions: Sequence[int], asked: Sequence[tuple[int, bool, bool]]) -> list[tuple[bool, bool]]:
        """Which moves of this timestep's decisions the rule allows.

        :param positions: each train's state id, -1 off the map (list of int ``[n]``).
        :param asked: the pending decisions as ``(handle, dispatch?, has Deviate?)``, in handle order.
        :return: per entry of ``asked``: ``(Dispatch or Planned allowed, Deviate allowed)``; Wait and Stop always are.
        """
        # Every train on the map is committed to its stretch, or stands at a hold facing onward; those asked now
        # stand until they are served. In plain Python over the trains (at 80 of them each numpy call costs more).
        is_hold, offset, cache = self._is_hold, self.sim._offset_list, self._routes
        asked_now = {h for h, _, _ in asked}
        keys: set[int] = set()  # every committed edge
        commits: list[tuple[int, tuple]] = []  # (train, its committed edges)
        route_of: dict[int, tuple] = {}  # train -> edge sets of its possible routes
        for h, s in enumerate(positions):
            if s < 0:
                continue
            r = cache.get(offset[h] + s) or self.route(h, s)
            route_of[h] = (r.edge_set,)
            c = r.standing if (is_hold[s] or h in asked_now) else r.stretch
            keys.update(c)
            commits.append((h, c))

        start = self.sim._start_list
        owner: dict[int, list[int]] = {}  # edge -> trains committed to it, built at the first edge met
        memo: dict[int, tuple[int, bool]] = {}  # id of a dispatch route -> (grants so far, its answer then)
        n_granted = 0
        order = sorted(range(len(asked)), key=lambda i: (asked[i][1], asked[i][0]))  # on the map first, by handle
        out: list[tuple[bool, bool]] = [(True, True)] * len(asked)
        for i in order:
            h, dispatch, has_alt = asked[i]
            s = start[h] if dispatch else positions[h]
            options = [cache.get(offset[h] + s) or self.route(h, s)]
            if has_alt:
                options.append(self.deviation(h, s))
            ok = []
            for r in options:
                # Trains waiting at one start for one target ask the same question: answered once per grant.
                seen = memo.get(id(r))
                if seen is not None and seen[0] == n_granted:
                    ok.append(seen[1])
                    continue
                met = r.rev_set.intersection(keys)  # committed edges running the other way over r
                if met and not owner:
                    for b, c in commits:
                        for e in c:
                            owner.setdefault(e, []).append(b)
                good = not (met and _meets(h, r.stretch_rev, met, owner, route_of))
                if dispatch:  # off the map: the train is committed to nothing, so the answer is its route's alone
                    memo[id(r)] = (n_granted, good)
                ok.append(good)
            out[i] = (ok[0], len(ok) > 1 and ok[1])
            granted = [r for r, good in zip(options, ok) if good]
            if granted:
                n_granted += 1
                route_of[h] = tuple(r.edge_set for r in granted)
                for r in granted:
                    c = r.standing if dispatch and is_hold[s] else r.stretch
                    keys.update(c)
                    commits.append((h, c))
                    if owner:
                        for e in c:
                            owner.setdefault(e, []).append(h)
        return out


def _meets(h: int, stretch_rev: frozenset, met: set[int], owner: dict[int, list[int]], route_of: dict[int, tuple]) -> bool:
    """Whether a move of train ``h`` meets a committed train head-on (the rule of the module docstring): ``met`` are the
    committed edges running the other way over the move's route, ``stretch_rev`` its stretch reversed, ``owner`` the
    trains committed to each edge and ``route_of`` each train's possible routes."""
    for e in met:
        for b in owner[e]:
            if b != h and any(not stretch_rev.isdisjoint(es) for es in route_of[b]):
                return True
    return False
