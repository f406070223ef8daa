"""The train-conflict graph: one observation of every train of a timestep, and who must coordinate with whom.

Nodes are train slots (slot ``i`` = train ``i``; ``n_slots`` >= the level's trains, the rest padding). A node is
*present* for a train on the map or still to depart (not arrived, and still able to arrive by ``T_max`` if it is
off the map). Two present trains are joined when their *look-ahead paths* share a cell.

*Look-ahead path* of a train: its planned (shortest) path from its current state (off the map: its start state)
over the next ``horizon`` cells, extended to the end of the track section it is in at the horizon (up to the next
switch cell), so that two trains at either end of a long single track always meet. All trains are assumed
unhindered, as in the MAPF observation's predicted conflicts.

An edge ``i -> j`` is described from ``i``'s side (the graph is symmetric; ``j -> i`` swaps the two distances):
whether the trains run against each other on a shared cell (*opposing*: ``j``'s heading there can leave the cell
towards where ``i`` came from, the MAPF observation's rule), in the same direction (the same state), or only cross
or merge; ``i``'s distance along its path to the first shared cell of that path, and ``j``'s distance along its own
path to that same cell (two trains facing each other on a single track: 0 and the track's length; a follower:
who is ahead); the number of shared cells; whether
a passing place (a switch cell) lies strictly inside the shared stretch of ``i``'s path; and the slack
difference. Each node keeps its ``k`` most urgent neighbours: opposing ones first, then by the nearer of the two
distances (:data:`EDGE_FEATURES`).

Node features (:data:`NODE_FEATURES`) are the train's MAPF observation
(:class:`~sb3_flatland.observations.mapf.MapfObservation`, 3 rows of 53 features: its own vector, with its branches,
and the own vectors of the first trains met on either branch; off the map from the start state), so a node holds
what the per-train router sees, followed by the decision the train has pending this timestep (dispatch, routing or
none) and its allowed actions. A dispatching train's view of the trains it would
meet, which the MADS observation gives as a list of every train, is here its edges.

## Features

| idx | node feature | meaning |
|---|---|---|
| 0-52 | `present` ... `alt_alt_travel_cost` | the train's own MAPF vector (row 0 of the MAPF observation, whose table is in the MAPF module and docs/views.md) |
| 53-105 | `met_planned_present` ... `met_planned_alt_alt_travel_cost` | row 1 of the MAPF observation: the own vector of the first train met on the planned branch (zeros if none) |
| 106-158 | `met_alt_present` ... `met_alt_alt_alt_travel_cost` | row 2 of the MAPF observation: the own vector of the first train met on the alternative branch (look_through layout without an alternative: on the planned track beyond the junction; zeros if none) |
| 159 | `pending_dispatch` | the train has a dispatch decision this timestep [{0, 1}] |
| 160 | `pending_routing` | the train has a routing decision this timestep [{0, 1}] |
| 161 | `no_decision` | the train has no decision this timestep [{0, 1}] |
| 162 | `on_map` | the train stands on the map [{0, 1}] |
| 163 | `may_deviate` | routing decision: Deviate is allowed [{0, 1}] |
| 164 | `may_stop` | routing decision: Stop is allowed [{0, 1}] |

| idx | edge feature | meaning |
|---|---|---|
| 0 | `opposing` | the two trains run against each other on a shared cell [{0, 1}] |
| 1 | `same_direction` | they are in the same state on a shared cell (one follows the other) [{0, 1}] |
| 2 | `crossing` | neither: they only cross (diamond) or merge [{0, 1}] |
| 3 | `dist_self` | cells along this train's look-ahead path to the first shared cell [/ horizon, clip [0, 1]] |
| 4 | `dist_other` | cells along the other train's look-ahead path to that same cell [/ horizon, clip [0, 1]] |
| 5 | `shared_len` | shared cells (of this train's look-ahead path) [/ horizon, clip [0, 1]] |
| 6 | `passing_place` | a switch cell lies strictly inside the shared stretch of this train's path [{0, 1}] |
| 7 | `slack_diff` | this train's slack minus the other's (MAPF feature 3, latest arrival - now - travel time) [/ T_max, clip [-1, 1]] |

Static parts (section ends per state, the MAPF tables) are built once per map; one :meth:`ConflictGraph.build`
per timestep costs a few vectorised passes over ``n_trains x horizon`` path cells.
"""

from __future__ import annotations

from typing import Sequence

import gymnasium as gym
import numpy as np
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.observations.mapf import MAPF_FEATURES, MapfObservation, check_three_row_layout, segment_table
from sb3_flatland.sim.decisions import Decision, DecisionKind

#: Default look-ahead in cells (before the extension to the section's end).
DEFAULT_HORIZON = 20
#: Attribute of a timestep model (saved in its zip): the horizon of the graph it was trained on (absent: the default,
#: which the recorded shards use). The slot and neighbour counts are in its observation space.
GRAPH_HORIZON_ATTR = "sb3_flatland_graph_horizon"
#: Default neighbours kept per node.
DEFAULT_K = 8
#: Default train slots (level 4 has 80 trains).
DEFAULT_SLOTS = 80
#: Actions per slot: the routing layer's three; a dispatch decision uses the first two (Dispatch, Wait).
N_SLOT_ACTIONS = 3
_DONE = int(TrainState.DONE)

_PENDING_FEATURES = [
    ("pending_dispatch", "the train has a dispatch decision this timestep", "{0, 1}"),
    ("pending_routing", "the train has a routing decision this timestep", "{0, 1}"),
    ("no_decision", "the train has no decision this timestep", "{0, 1}"),
    ("on_map", "the train stands on the map", "{0, 1}"),
    ("may_deviate", "routing decision: Deviate is allowed", "{0, 1}"),
    ("may_stop", "routing decision: Stop is allowed", "{0, 1}"),
]
#: The three MAPF rows a node holds: ``(name prefix, what the row describes)``.
_MAPF_ROWS = [
    ("", "the train's own MAPF vector (row 0 of the MAPF observation, whose table is in the MAPF module and docs/views.md)"),
    ("met_planned_", "row 1 of the MAPF observation: the own vector of the first train met on the planned branch (zeros if none)"),
    ("met_alt_", "row 2 of the MAPF observation: the own vector of the first train met on the alternative branch (look_through "
                 "layout without an alternative: on the planned track beyond the junction; zeros if none)"),
]
#: ``(name, description)`` of the node features, in order: the three MAPF rows (53 each), then the pending decision.
NODE_FEATURES: list[tuple[str, str]] = (
    [(prefix + n, f"{what}: {d}") for prefix, what in _MAPF_ROWS for n, d in MAPF_FEATURES]
    + [(n, f"{m} [{z}]") for n, m, z in _PENDING_FEATURES]
)
N_NODE_FEATURES = len(NODE_FEATURES)
_N_MAPF = len(_MAPF_ROWS) * len(MAPF_FEATURES)

_EDGE_SPEC = [
    ("opposing", "the two trains run against each other on a shared cell", "{0, 1}"),
    ("same_direction", "they are in the same state on a shared cell (one follows the other)", "{0, 1}"),
    ("crossing", "neither: they only cross (diamond) or merge", "{0, 1}"),
    ("dist_self", "cells along this train's look-ahead path to the first shared cell", "/ horizon, clip [0, 1]"),
    ("dist_other", "cells along the other train's look-ahead path to that same cell", "/ horizon, clip [0, 1]"),
    ("shared_len", "shared cells (of this train's look-ahead path)", "/ horizon, clip [0, 1]"),
    ("passing_place", "a switch cell lies strictly inside the shared stretch of this train's path", "{0, 1}"),
    ("slack_diff", "this train's slack minus the other's (MAPF feature 3, latest arrival - now - travel time)",
     "/ T_max, clip [-1, 1]"),
]
#: ``(name, description)`` of the edge features, in order.
EDGE_FEATURES: list[tuple[str, str]] = [(n, f"{m} [{z}]") for n, m, z in _EDGE_SPEC]
N_EDGE_FEATURES = len(EDGE_FEATURES)


class ConflictGraphError(Sb3FlatlandError, ValueError):
    """A conflict graph that cannot be built as asked (too few slots, bad horizon or neighbour count)."""


def feature_tables() -> str:
    """The node and edge feature tables as Markdown (the same as in this module's docstring and ``docs/views.md``)."""
    lines = ["| idx | node feature | meaning |", "|---|---|---|"]
    n_mapf = len(MAPF_FEATURES)
    for r, (prefix, what) in enumerate(_MAPF_ROWS):
        first, last = MAPF_FEATURES[0][0], MAPF_FEATURES[-1][0]
        lines.append(f"| {r * n_mapf}-{(r + 1) * n_mapf - 1} | `{prefix}{first}` ... `{prefix}{last}` | {what} |")
    lines += [f"| {_N_MAPF + i} | `{n}` | {m} [{z}] |" for i, (n, m, z) in enumerate(_PENDING_FEATURES)]
    lines += ["", "| idx | edge feature | meaning |", "|---|---|---|"]
    lines += [f"| {i} | `{n}` | {d} |" for i, (n, d) in enumerate(EDGE_FEATURES)]
    return "\n".join(lines)


def conflict_graph_space(n_slots: int = DEFAULT_SLOTS, k: int = DEFAULT_K) -> gym.spaces.Dict:
    """The observation space of one timestep's graph.

    - ``nodes``: float32 ``[n_slots, N_NODE_FEATURES]``;
    - ``node_mask``: float32 ``[n_slots]``, 1 for a present train;
    - ``nbr_index``: int64 ``[n_slots, k]``, slot of each neighbour (0 where padding);
    - ``nbr_attr``: float32 ``[n_slots, k, N_EDGE_FEATURES]``;
    - ``nbr_mask``: float32 ``[n_slots, k]``, 1 for a real edge.
    """
    return gym.spaces.Dict({
        "nodes": gym.spaces.Box(-1.0, 1.0, (n_slots, N_NODE_FEATURES), np.float32),
        "node_mask": gym.spaces.Box(0.0, 1.0, (n_slots,), np.float32),
        "nbr_index": gym.spaces.Box(0, max(n_slots - 1, 0), (n_slots, k), np.int64),
        "nbr_attr": gym.spaces.Box(-1.0, 1.0, (n_slots, k, N_EDGE_FEATURES), np.float32),
        "nbr_mask": gym.spaces.Box(0.0, 1.0, (n_slots, k), np.float32),
    })


def slot_masks(decisions: Sequence[Decision], n_slots: int) -> np.ndarray:
    """bool ``[n_slots, 3]``: the allowed actions of each slot's pending decision; a slot without one allows only
    action 0 (a placeholder that is never carried out), a dispatch decision its two actions."""
    mask = np.zeros((n_slots, N_SLOT_ACTIONS), dtype=bool)
    mask[:, 0] = True
    for d in decisions:
        mask[d.handle] = False
        mask[d.handle, : d.mask.shape[0]] = d.mask
    return mask


class ConflictGraph:
    """Builds the conflict graph of a :class:`~sb3_flatland.sim.simulator.Simulator`'s current timestep.

    :param sim: the simulator.
    :param n_slots: train slots of the padded graph (>= the simulator's trains).
    :param k: neighbours kept per node.
    :param horizon: look-ahead in cells.
    :param mapf_layout: layout of the MAPF vectors of the nodes.
    :raises ConflictGraphError: for fewer slots than trains, or a horizon or ``k`` below 1.
    """

    def __init__(self, sim, n_slots: int = DEFAULT_SLOTS, k: int = DEFAULT_K, horizon: int = DEFAULT_HORIZON,
                 mapf_layout: str = "look_through") -> None:
        if n_slots < sim.n_trains:
            raise ConflictGraphError(f"{n_slots} slots cannot hold the {sim.n_trains} trains of this level")
        if k < 1 or horizon < 1:
            raise ConflictGraphError(f"k={k} and horizon={horizon} must be >= 1")
        self.sim, self.n_slots, self.k, self.horizon = sim, int(n_slots), int(k), int(horizon)
        self.space = conflict_graph_space(self.n_slots, self.k)
        self.mapf = MapfObservation(sim, layout=check_three_row_layout(mapf_layout, "the conflict graph"))
        g = sim.graph
        seg = segment_table(g)
        n_states = g.n_states
        self._n_states = n_states
        sentinel = np.full((sim.planned_next.shape[0], 1), n_states, dtype=np.int64)
        #: Planned successor per target row, ``n_states`` where none (and for the sentinel state).
        self._planned = np.concatenate([np.where(sim.planned_next >= 0, sim.planned_next, n_states), sentinel], axis=1)
        switch_cell = g.is_decision.reshape(-1, 4).any(axis=1)
        self._switch_cell = np.concatenate([switch_cell, [True]])
        self._opp_mask = seg.opp_mask  # [n_states + 1, 4]
        # The extension runs at most one section (the longest static segment) past the horizon.
        self._max_len = self.horizon + int(seg.l_max)
        self._t_idx = np.asarray(sim.target_index, dtype=np.int64)
        self._start = np.asarray(sim.start_state, dtype=np.int64)
        self._min_travel = np.asarray(sim.min_travel_time, dtype=np.int64)

    # -------------------------------------------------------------- public
    def present(self) -> np.ndarray:
        """bool ``[n_trains]``: trains on the map, or off it and still able to arrive by ``T_max``."""
        sim = self.sim
        pos = np.asarray(sim.positions)
        tstate = np.asarray(sim.train_states)
        onmap = pos >= 0
        feasible = sim.elapsed_steps + self._min_travel <= sim.max_episode_steps
        return (tstate != _DONE) & (onmap | feasible)

    def paths(self, trains: np.ndarray) -> np.ndarray:
        """int64 ``[len(trains), L]``: the look-ahead path states of ``trains`` (``n_states`` past a path's end)."""
        sim = self.sim
        pos = np.asarray(sim.positions)[trains]
        ns = self._n_states
        cur = np.where(pos >= 0, pos, self._start[trains])
        t = self._t_idx[trains]
        cols = [cur]
        for step in range(1, self._max_len):
            nxt = self._planned[t, cur]
            if step >= self.horizon:  # past the horizon: only to the end of the current section
                nxt = np.where(self._switch_cell[np.minimum(cur, ns) // 4] | (cur >= ns), ns, nxt)
            cur = nxt
            if (cur >= ns).all():
                break
            cols.append(cur)
        return np.stack(cols, axis=1)

    def edges(self, trains: np.ndarray) -> dict[str, np.ndarray]:
        """Every directed edge between ``trains`` (handles, int64), unpruned.

        :return: ``src``, ``dst`` (handles, int64 ``[E]``), ``opposing``, ``same``, ``passing`` (bool ``[E]``),
            ``dist_src`` (cells to ``src``'s first shared cell), ``dist_dst`` (``dst``'s cells to that cell), ``shared``
            (int64 ``[E]``, cells).
        """
        ns = self._n_states
        empty = {k: np.zeros(0, dtype=np.int64) for k in ("src", "dst", "dist_src", "dist_dst", "shared")}
        empty.update({k: np.zeros(0, dtype=bool) for k in ("opposing", "same", "passing")})
        if trains.size < 2:
            return empty
        P = self.paths(trains)
        n_loc = trains.size
        row, k = np.nonzero(P < ns)  # row-major: k ascending within a train
        st = P[row, k]
        cell = st // 4
        # Entries grouped by cell, one per (train, cell): its first visit (a path may loop back through a cell).
        ck = cell * n_loc + row
        order = np.argsort(ck, kind="stable")
        ck, row, k, st, cell = ck[order], row[order], k[order], st[order], cell[order]
        first = np.r_[True, ck[1:] != ck[:-1]]
        row, k, st, cell = row[first], k[first], st[first], cell[first]
        # Self-join the entries of each cell.
        starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
        sizes = np.diff(np.r_[starts, cell.size])
        if not (sizes > 1).any():
            return empty
        grp = np.repeat(np.arange(starts.size), sizes)
        m = np.where(sizes > 1, sizes, 0)[grp]
        a = np.repeat(np.arange(cell.size), m)
        offs = np.arange(a.size) - np.repeat(np.cumsum(m) - m, m)
        b = starts[grp[a]] + offs
        keep = row[a] != row[b]
        a, b = a[keep], b[keep]
        # Aggregate per ordered pair on dense [n_loc * n_loc] arrays (n_loc <= 80: cheaper than sorting the pairs).
        key = row[a] * n_loc + row[b]
        n_pairs = n_loc * n_loc
        shared = np.bincount(key, minlength=n_pairs)
        # The smallest k of src, and dst's k at that same cell, in one reduction: k_src * M + k_dst.
        M = P.shape[1] + 1
        best = np.full(n_pairs, np.iinfo(np.int64).max)
        np.minimum.at(best, key, k[a] * M + k[b])
        last_src = np.zeros(n_pairs, dtype=np.int64)
        np.maximum.at(last_src, key, k[a])
        dist_src, dist_dst = best // M, best % M
        opposing = np.bincount(key, weights=self._opp_mask[st[a], st[b] % 4], minlength=n_pairs) > 0
        same = np.bincount(key, weights=st[a] == st[b], minlength=n_pairs) > 0
        inside = self._switch_cell[cell[a]] & (k[a] > dist_src[key]) & (k[a] < last_src[key])
        passing = np.bincount(key, weights=inside, minlength=n_pairs) > 0
        pair = np.flatnonzero(shared)
        return {"src": trains[pair // n_loc], "dst": trains[pair % n_loc], "opposing": opposing[pair],
                "same": same[pair] & ~opposing[pair], "passing": passing[pair], "dist_src": dist_src[pair],
                "dist_dst": dist_dst[pair], "shared": shared[pair].astype(np.int64)}

    def build(self, decisions: Sequence[Decision] = ()) -> dict[str, np.ndarray]:
        """The padded graph of the current timestep (:func:`conflict_graph_space`).

        :param decisions: the pending decisions of this timestep (their kinds and masks become node features).
        """
        S, K = self.n_slots, self.k
        out = {key: np.zeros(space.shape, dtype=space.dtype) for key, space in self.space.spaces.items()}
        trains = np.flatnonzero(self.present()).astype(np.int64)
        if trains.size == 0:
            return out
        rows = self.mapf.build(trains)  # [m, 3, 53]: own vector, first trains met on either branch
        vec = rows[:, 0]
        nodes = out["nodes"]
        n_mapf = _N_MAPF
        nodes[trains, :n_mapf] = rows.reshape(trains.size, -1)
        pending = np.full(S, 2, dtype=np.int64)
        if decisions:
            handles = np.fromiter((d.handle for d in decisions), np.int64, len(decisions))
            pending[handles] = np.fromiter((int(d.kind) for d in decisions), np.int64, len(decisions))
            route = [d for d in decisions if d.kind == DecisionKind.ROUTING]
            if route:
                masks = np.stack([d.mask for d in route])
                nodes[[d.handle for d in route], n_mapf + 4: n_mapf + 6] = masks[:, 1:3]
        nodes[trains, n_mapf + pending[trains]] = 1.0
        nodes[trains, n_mapf + 3] = np.asarray(self.sim.positions)[trains] >= 0
        out["node_mask"][trains] = 1.0

        e = self.edges(trains)
        if e["src"].size == 0:
            return out
        H = float(self.horizon)
        slack = np.zeros(S)
        slack[trains] = vec[:, 3]
        # Keep each node's K most urgent neighbours: opposing first, then the nearer first shared cell.
        urgency = np.where(e["opposing"], 0, 1) * 10**6 + np.minimum(e["dist_src"], e["dist_dst"])
        order = np.lexsort((e["dst"], urgency, e["src"]))
        src = e["src"][order]
        rank = np.arange(src.size) - np.searchsorted(src, src, side="left")
        sel = order[rank < K]
        slot = rank[rank < K]
        s, d = e["src"][sel], e["dst"][sel]
        out["nbr_index"][s, slot] = d
        out["nbr_mask"][s, slot] = 1.0
        attr = np.stack([
            e["opposing"][sel], e["same"][sel], ~(e["opposing"][sel] | e["same"][sel]),
            np.minimum(e["dist_src"][sel] / H, 1.0), np.minimum(e["dist_dst"][sel] / H, 1.0),
            np.minimum(e["shared"][sel] / H, 1.0), e["passing"][sel], np.clip(slack[s] - slack[d], -1.0, 1.0),
        ], axis=1).astype(np.float32)
        out["nbr_attr"][s, slot] = attr
        return out

