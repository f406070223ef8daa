"""MAPF (routing) observation: a ``[3, 53]`` tensor per train at a decision point.

Follows the paper's MAPF observation (a refinement of Flatland's ``TreeObsForRailEnv``): the track
ahead of a train is cut into *segments* (runs of cells between switches, collapsed into one node),
the two depth-1 branches (planned = shortest, alternative) are described in detail, the four depth-2
branches only by deadlock presence, length and travel cost, and the train also sees the own vectors
of the first train met on each depth-1 branch.

Rows of :meth:`MapfObservation.build`:

- row 0: the train's own vector (:meth:`MapfObservation.train_vectors`);
- row 1: the own vector of the first train met on its planned depth-1 branch (zeros if none);
- row 2: the own vector of the first train met on its alternative depth-1 branch (zeros if none or
  if there is no alternative).

A train is *met* on a branch when it occupies a cell of that branch's segment; the first one is the
one closest along the segment. Row vectors are the other train's own view from its current state.

## Definitions

*Current state* ``s``: the train's state on the map, or its start state while it is off the map
(waiting to depart). Arrived (DONE) trains have an all-zero vector.

*Branches* of ``s``: the planned branch starts at ``planned_next[t, s]`` (if the target is
unreachable from ``s``, at the successor through the first exit in the order straight, left, right);
the alternative branch, only at a decision state (more than one exit), starts at ``alt_next[t, s]``
(none when -1, i.e. the alternative cannot reach the target; same rule as the routing mask).

*Segment* of a branch: the states from the branch's first state on, following single-exit states,
up to and including the first state that is

- in a *switch cell* (a cell where some heading has more than one exit: a facing switch, where the
  train can choose, or a trailing/merging one, where other trains can join or leave the track),
- a dead end (the only exit reverses the train),
- the train's target cell (the only dynamic rule: the static segment is cut there),
- or the state before the segment would come back to its own first state (a ring without switches).

Segments therefore are the track sections between switches: a train running the other way on a
segment cannot get out of the way before the segment's end. (On the hand-made passing loop, both
branches at ``S`` end at ``M``: 3 cells on the main line, 5 on the siding.) The static segments are
precomputed once per rail graph as padded arrays and shared by all builders of that map.

*Same direction*: a train on a segment cell in exactly the segment's state there (same heading).
*Opposing*: a train on a segment cell whose heading lets it leave the cell towards where the segment
came from (it runs against us on this track); perpendicular traffic on a diamond crossing is neither.

*Depth 2*: at the end state ``e`` of a depth-1 segment that did not end at the target, the planned
sub-branch starts at ``planned_next[t, e]`` (same fallback) and the alternative one at
``alt_next[t, e]`` if ``e`` is a decision state, both by the observing train's own distance table.

*Predicted conflicts*: the other on-map trains whose planned path (state ``k`` cells ahead of their
current state, ``1 <= k <= 2 * segment length``, all trains assumed unhindered) enters an opposing
state of one of the segment's cells; a train already running against us on the segment counts too.

Normalisation: distances and lengths are divided by ``D = 2 * (width + height)`` and clipped to
``[0, 1]`` (unreachable = 1); times by ``T_max``; train counts by ``COUNT_NORM = 10`` (clipped).
Every feature of a branch that does not exist is 0 (``exists`` = 0 tells it apart).

## Features

Blocks: A, the train (0-8); B, depth-1 branches (planned 9-22, alternative 23-36, 14 each);
C, depth-2 sub-branches (planned->planned 37-40, planned->alternative 41-44,
alternative->planned 45-48, alternative->alternative 49-52, 4 each).

| idx | name | meaning | normalisation |
|---|---|---|---|
| 0 | `present` | 1 for a train; rows without a train (and arrived trains) are all zeros | {0, 1} |
| 1 | `speed` | maximum speed in cells per timestep | (0, 1] |
| 2 | `dist_target` | cells from the current state to the target along the planned path | / D, clip [0, 1]; unreachable 1 |
| 3 | `slack` | latest_arrival - now - travel time (dist x steps per cell; off the map: minimum travel time incl. dispatch) | / T_max, clip [-1, 1]; unreachable -1 |
| 4 | `time_left` | T_max - now | / T_max, [0, 1] |
| 5 | `malfunction` | the train is broken down | {0, 1} |
| 6 | `malfunction_left` | timesteps until the breakdown is over | / 50, clip [0, 1] |
| 7 | `at_decision` | the current state is a decision state (more than one exit) | {0, 1} |
| 8 | `stopped` | Flatland state STOPPED (held by a Stop action) | {0, 1} |
| 9 | `planned_exists` | planned branch: the branch exists | {0, 1} |
| 10 | `planned_is_shortest` | planned branch: 1 on the planned (shortest) branch, 0 on the alternative | {0, 1} |
| 11 | `planned_seg_len` | planned branch: cells in the branch's segment | / D, clip [0, 1] |
| 12 | `planned_dist_target` | planned branch: cells to the target through this branch (1 + distance from its first state) | / D, clip [0, 1]; unreachable 1 |
| 13 | `planned_extra_cost` | planned branch: dist_target of this branch minus that of the planned branch | / D, clip [0, 1] |
| 14 | `planned_target_on_seg` | planned branch: the train's target cell is on the segment (the segment ends there) | {0, 1} |
| 15 | `planned_n_same` | planned branch: other trains on the segment in the same direction (same state) | / 10, clip [0, 1] |
| 16 | `planned_n_opposing` | planned branch: other trains on the segment running against this train | / 10, clip [0, 1] |
| 17 | `planned_dist_opposing` | planned branch: cells to the first opposing train | / D, clip [0, 1]; 1 if none |
| 18 | `planned_dist_same` | planned branch: cells to the first same-direction train | / D, clip [0, 1]; 1 if none |
| 19 | `planned_met_malfunction` | planned branch: the first train met on the segment is broken down | {0, 1} |
| 20 | `planned_deadlock` | planned branch: a deadlocked train occupies a cell of the segment | {0, 1} |
| 21 | `planned_ends_at_decision` | planned branch: the segment ends at a decision state of this train (not at its target, a merge or a dead end) | {0, 1} |
| 22 | `planned_n_predicted_conflicts` | planned branch: other on-map trains whose planned path (1..2 x seg_len cells ahead) enters the segment against this train | / 10, clip [0, 1] |
| 23 | `alt_exists` | alternative branch: the branch exists | {0, 1} |
| 24 | `alt_is_shortest` | alternative branch: 1 on the planned (shortest) branch, 0 on the alternative | {0, 1} |
| 25 | `alt_seg_len` | alternative branch: cells in the branch's segment | / D, clip [0, 1] |
| 26 | `alt_dist_target` | alternative branch: cells to the target through this branch (1 + distance from its first state) | / D, clip [0, 1]; unreachable 1 |
| 27 | `alt_extra_cost` | alternative branch: dist_target of this branch minus that of the planned branch | / D, clip [0, 1] |
| 28 | `alt_target_on_seg` | alternative branch: the train's target cell is on the segment (the segment ends there) | {0, 1} |
| 29 | `alt_n_same` | alternative branch: other trains on the segment in the same direction (same state) | / 10, clip [0, 1] |
| 30 | `alt_n_opposing` | alternative branch: other trains on the segment running against this train | / 10, clip [0, 1] |
| 31 | `alt_dist_opposing` | alternative branch: cells to the first opposing train | / D, clip [0, 1]; 1 if none |
| 32 | `alt_dist_same` | alternative branch: cells to the first same-direction train | / D, clip [0, 1]; 1 if none |
| 33 | `alt_met_malfunction` | alternative branch: the first train met on the segment is broken down | {0, 1} |
| 34 | `alt_deadlock` | alternative branch: a deadlocked train occupies a cell of the segment | {0, 1} |
| 35 | `alt_ends_at_decision` | alternative branch: the segment ends at a decision state of this train (not at its target, a merge or a dead end) | {0, 1} |
| 36 | `alt_n_predicted_conflicts` | alternative branch: other on-map trains whose planned path (1..2 x seg_len cells ahead) enters the segment against this train | / 10, clip [0, 1] |
| 37 | `planned_planned_exists` | depth 2, planned -> planned: the depth-2 sub-branch exists | {0, 1} |
| 38 | `planned_planned_deadlock` | depth 2, planned -> planned: a deadlocked train occupies a cell of its segment | {0, 1} |
| 39 | `planned_planned_seg_len` | depth 2, planned -> planned: cells in its segment | / D, clip [0, 1] |
| 40 | `planned_planned_travel_cost` | depth 2, planned -> planned: cells from the current state to the target through the depth-1 segment and this sub-branch | / D, clip [0, 1]; unreachable 1 |
| 41 | `planned_alt_exists` | depth 2, planned -> alternative: the depth-2 sub-branch exists | {0, 1} |
| 42 | `planned_alt_deadlock` | depth 2, planned -> alternative: a deadlocked train occupies a cell of its segment | {0, 1} |
| 43 | `planned_alt_seg_len` | depth 2, planned -> alternative: cells in its segment | / D, clip [0, 1] |
| 44 | `planned_alt_travel_cost` | depth 2, planned -> alternative: cells from the current state to the target through the depth-1 segment and this sub-branch | / D, clip [0, 1]; unreachable 1 |
| 45 | `alt_planned_exists` | depth 2, alternative -> planned: the depth-2 sub-branch exists | {0, 1} |
| 46 | `alt_planned_deadlock` | depth 2, alternative -> planned: a deadlocked train occupies a cell of its segment | {0, 1} |
| 47 | `alt_planned_seg_len` | depth 2, alternative -> planned: cells in its segment | / D, clip [0, 1] |
| 48 | `alt_planned_travel_cost` | depth 2, alternative -> planned: cells from the current state to the target through the depth-1 segment and this sub-branch | / D, clip [0, 1]; unreachable 1 |
| 49 | `alt_alt_exists` | depth 2, alternative -> alternative: the depth-2 sub-branch exists | {0, 1} |
| 50 | `alt_alt_deadlock` | depth 2, alternative -> alternative: a deadlocked train occupies a cell of its segment | {0, 1} |
| 51 | `alt_alt_seg_len` | depth 2, alternative -> alternative: cells in its segment | / D, clip [0, 1] |
| 52 | `alt_alt_travel_cost` | depth 2, alternative -> alternative: cells from the current state to the target through the depth-1 segment and this sub-branch | / D, clip [0, 1]; unreachable 1 |

The same list is :data:`MAPF_FEATURES` (and :func:`feature_table`).

## Layouts

``paper`` (the default) is the layout above. ``look_through`` (``MapfObservation(sim, layout="look_through")``,
used by the imitation-trained ``maze`` agent) differs in one place: where a train has no alternative branch
(above all at a holding decision in the last cells before a junction, whose planned segment is only the stub
up to the junction), the alternative block 23-36 and row 2 describe the *planned track beyond the planned
segment's end* instead (the next segment along the planned path: the section that holding the train protects),
marked by ``alt_is_shortest`` = 1; the depth-2 block of that half follows from its end as usual. Without it a
holding decision does not show the trains on the section it is about. These two have the same space; a
model records its layout (:data:`MAPF_LAYOUT_ATTR`), so it is always fed the layout it was trained on.

``plan`` is ``look_through`` plus a fourth row, *the plan*: what the rescheduler, run beside the router
(:class:`~sb3_flatland.controllers.plan_beside.PlanBeside`), has planned for the deciding train. Its space is
``Box(4, 53)`` (:func:`mapf_space`); the routing layer's builder adds that row, since someone must run the
planner, and the conflict graph does not serve it. Row 3 holds :data:`PLAN_FEATURES` at 0-4 (``has_plan``,
``planned_wait`` / 32 clipped to 1, and the planner's answer one-hot: ``plan_planned``, ``plan_deviate``,
``plan_stop``) and 0 at 5-52.
"""

from __future__ import annotations

import weakref
from typing import Optional

import gymnasium as gym
import numpy as np
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.sim.rail_graph import UNREACHABLE, RailGraph

N_FEATURES = 53
N_ROWS = 3
#: Attribute of a model (saved in its zip) naming the MAPF layout it was trained on; older models: ``paper``.
MAPF_LAYOUT_ATTR = "sb3_flatland_mapf_layout"
#: Observation layouts: ``paper`` (the paper's, the default), ``look_through`` and ``plan`` (see the module docstring).
MAPF_LAYOUTS = ("paper", "look_through", "plan")
#: The layout with the plan's row: it needs a planner beside the router.
PLAN_LAYOUT = "plan"
#: ``(name, description)`` of the features of the plan's row (row 3 of the ``plan`` layout), in order.
PLAN_FEATURES: list[tuple[str, str]] = [
    ("has_plan", "the planner has a path for this train [{0, 1}]"),
    ("planned_wait", "timesteps until the plan moves this train next (1 without a plan) [/ 32, clip [0, 1]]"),
    ("plan_planned", "the planner answers Planned here [{0, 1}]"),
    ("plan_deviate", "the planner answers Deviate here [{0, 1}]"),
    ("plan_stop", "the planner answers Stop here [{0, 1}]"),
]
#: Train counts are divided by this and clipped to 1.
COUNT_NORM = 10.0
#: Malfunction durations are divided by this and clipped to 1 (the paper's levels: 20-50 steps).
MALFUNCTION_NORM = 50.0

# (name, meaning, normalisation) of the features of each block.
_TRAIN_FEATURES = [
    ("present", "1 for a train; rows without a train (and arrived trains) are all zeros", "{0, 1}"),
    ("speed", "maximum speed in cells per timestep", "(0, 1]"),
    ("dist_target", "cells from the current state to the target along the planned path", "/ D, clip [0, 1]; unreachable 1"),
    ("slack", "latest_arrival - now - travel time (dist x steps per cell; off the map: minimum travel time incl. dispatch)",
     "/ T_max, clip [-1, 1]; unreachable -1"),
    ("time_left", "T_max - now", "/ T_max, [0, 1]"),
    ("malfunction", "the train is broken down", "{0, 1}"),
    ("malfunction_left", "timesteps until the breakdown is over", "/ 50, clip [0, 1]"),
    ("at_decision", "the current state is a decision state (more than one exit)", "{0, 1}"),
    ("stopped", "Flatland state STOPPED (held by a Stop action)", "{0, 1}"),
]
_BRANCH_FEATURES = [
    ("exists", "the branch exists", "{0, 1}"),
    ("is_shortest", "1 on the planned (shortest) branch, 0 on the alternative", "{0, 1}"),
    ("seg_len", "cells in the branch's segment", "/ D, clip [0, 1]"),
    ("dist_target", "cells to the target through this branch (1 + distance from its first state)",
     "/ D, clip [0, 1]; unreachable 1"),
    ("extra_cost", "dist_target of this branch minus that of the planned branch", "/ D, clip [0, 1]"),
    ("target_on_seg", "the train's target cell is on the segment (the segment ends there)", "{0, 1}"),
    ("n_same", "other trains on the segment in the same direction (same state)", "/ 10, clip [0, 1]"),
    ("n_opposing", "other trains on the segment running against this train", "/ 10, clip [0, 1]"),
    ("dist_opposing", "cells to the first opposing train", "/ D, clip [0, 1]; 1 if none"),
    ("dist_same", "cells to the first same-direction train", "/ D, clip [0, 1]; 1 if none"),
    ("met_malfunction", "the first train met on the segment is broken down", "{0, 1}"),
    ("deadlock", "a deadlocked train occupies a cell of the segment", "{0, 1}"),
    ("ends_at_decision", "the segment ends at a decision state of this train (not at its target, a merge or a dead end)",
     "{0, 1}"),
    ("n_predicted_conflicts", "other on-map trains whose planned path (1..2 x seg_len cells ahead) enters the segment against this train",
     "/ 10, clip [0, 1]"),
]
_SUB_FEATURES = [
    ("exists", "the depth-2 sub-branch exists", "{0, 1}"),
    ("deadlock", "a deadlocked train occupies a cell of its segment", "{0, 1}"),
    ("seg_len", "cells in its segment", "/ D, clip [0, 1]"),
    ("travel_cost", "cells from the current state to the target through the depth-1 segment and this sub-branch",
     "/ D, clip [0, 1]; unreachable 1"),
]
_BRANCH_NAMES = {"planned": "planned branch", "alt": "alternative branch"}
_SUB_NAMES = {
    "planned_planned": "planned -> planned", "planned_alt": "planned -> alternative",
    "alt_planned": "alternative -> planned", "alt_alt": "alternative -> alternative",
}
_SPEC: list[tuple[str, str, str]] = (
    list(_TRAIN_FEATURES)
    + [(f"{b}_{n}", f"{label}: {m}", z) for b, label in _BRANCH_NAMES.items() for n, m, z in _BRANCH_FEATURES]
    + [(f"{b}_{n}", f"depth 2, {label}: {m}", z) for b, label in _SUB_NAMES.items() for n, m, z in _SUB_FEATURES]
)

#: ``(name, description)`` of each of the 53 features, in order (description = meaning [normalisation]).
MAPF_FEATURES: list[tuple[str, str]] = [(n, f"{m} [{z}]") for n, m, z in _SPEC]
assert len(MAPF_FEATURES) == N_FEATURES


def feature_table() -> str:
    """The markdown table of the features (as in the module docstring)."""
    lines = ["| idx | name | meaning | normalisation |", "|---|---|---|---|"]
    lines += [f"| {i} | `{n}` | {m} | {z} |" for i, (n, m, z) in enumerate(_SPEC)]
    return "\n".join(lines)


#: Index of the first feature of the planned / alternative depth-1 branch blocks.
BRANCH_OFFSETS = (9, 23)
#: Index of the first feature of the pp, pa, ap, aa depth-2 blocks.
SUB_OFFSETS = (37, 41, 45, 49)
FEATURE_INDEX = {name: i for i, (name, _) in enumerate(MAPF_FEATURES)}

_STOPPED = int(TrainState.STOPPED)
_DONE = int(TrainState.DONE)
_BIG_T = np.iinfo(np.int16).max


def _bounds() -> tuple[np.ndarray, np.ndarray]:
    low = np.zeros((N_ROWS, N_FEATURES), dtype=np.float32)
    high = np.ones((N_ROWS, N_FEATURES), dtype=np.float32)
    low[:, FEATURE_INDEX["slack"]] = -1.0
    return low, high


def mapf_space(layout: str = "paper") -> gym.spaces.Box:
    """The MAPF observation space: float32 ``Box(3, 53)`` (``Box(4, 53)`` in the ``plan`` layout: the plan's row,
    0..1), 0..1 except ``slack`` in -1..1 (map-independent)."""
    low, high = _bounds()
    if layout == PLAN_LAYOUT:
        low = np.vstack([low, np.zeros((1, N_FEATURES), np.float32)])
        high = np.vstack([high, np.ones((1, N_FEATURES), np.float32)])
    return gym.spaces.Box(low, high, shape=low.shape, dtype=np.float32)


def check_three_row_layout(layout: str, who: str) -> str:
    """``layout`` if ``who`` can serve it: a known layout other than ``plan``.

    :raises UnknownNameError: for an unknown layout, or ``plan`` (``who`` runs no planner beside the router).
    """
    from sb3_flatland.errors import UnknownNameError

    served = ", ".join(x for x in MAPF_LAYOUTS if x != PLAN_LAYOUT)
    if layout == PLAN_LAYOUT:
        raise UnknownNameError(f"{who}: the {PLAN_LAYOUT!r} MAPF layout needs a planner beside the router, which "
                               f"{who} does not run; here: {served}")
    if layout not in MAPF_LAYOUTS:
        raise UnknownNameError(f"{who}: unknown mapf_layout {layout!r}; known here: {served}")
    return layout


# ---------------------------------------------------------------------------------- static tables
class SegmentTable:
    """Static segments of every state of a rail graph (padded arrays, one extra sentinel row).

    Row ``n_states`` is the sentinel "no branch": length 0, all padding. Padding values are
    ``n_states`` in state arrays and ``n_cells`` in cell arrays.

    :ivar states: int64 ``[n_states + 1, L_max]``, the segment's states from its first state.
    :ivar cells: int64 ``[n_states + 1, L_max]``, their flat cells.
    :ivar length: int64 ``[n_states + 1]``, segment length in cells (static, before the target cut).
    :ivar opposing: int64 ``[n_states + 1, L_max, K]``, the opposing states at each segment cell.
    :ivar opp_mask: bool ``[n_states + 1, 4]``, heading ``h`` at the state's cell runs against it.
    :ivar first_succ: int64 ``[n_states + 1]``, successor through the first exit (straight, left,
        right, back), sentinel if none.
    """

    def __init__(self, g: RailGraph) -> None:
        n = g.n_states
        n_cells = g.height * g.width
        self.n_states, self.n_cells = n, n_cells
        heading = np.arange(n) % 4
        switch_cell = g.is_decision.reshape(-1, 4).any(axis=1)
        single = g.n_exits == 1
        single_exit = np.argmax(g.exits, axis=1)
        succ1 = np.where(single, g.successor[np.arange(n), single_exit], -1)
        dead_end = single & (single_exit == (heading + 2) % 4)
        stop = switch_cell[np.arange(n) // 4] | ~single | dead_end | (succ1 < 0)

        # Follow all chains at once.
        cols = [np.arange(n)]
        length = np.ones(n, dtype=np.int64)
        cur = np.arange(n)
        active = ~stop
        start = np.arange(n)
        while active.any():
            nxt = np.where(active, succ1[cur], n)
            cont = active & (nxt != start)
            length += cont
            col = np.where(cont, nxt, n)
            cols.append(col)
            cur = np.where(cont, nxt, cur)
            active = cont & ~stop[np.where(cont, nxt, 0)]
            if len(cols) > n:  # cannot happen on a consistent rail; guard against an endless loop
                break
        states = np.stack(cols, axis=1)
        states = np.concatenate([states, np.full((1, states.shape[1]), n)], axis=0)
        self.l_max = int(states.shape[1])
        self.states = states
        self.length = np.concatenate([length, [0]])
        self.cells = np.where(states < n, states // 4, n_cells)

        # Opposing headings: at the cell of state s = (c, h) heading h' != h runs against s if it can
        # leave c through exit (h + 2) % 4, i.e. back towards where s came from.
        opp_mask = np.zeros((n + 1, 4), dtype=bool)
        cell_base = (np.arange(n) // 4) * 4
        back = (heading + 2) % 4
        for hp in range(4):
            opp_mask[:n, hp] = g.exits[cell_base + hp, back] & (heading != hp)
        self.opp_mask = opp_mask
        cand = (self.cells[:, :, None] * 4 + np.arange(4)[None, None, :])  # [N, L, 4]
        ok = opp_mask[states]  # [N, L, 4]; the sentinel row (padding) is all False
        cand = np.where(ok, cand, n)
        cand.sort(axis=2)
        k = max(1, int(ok.sum(axis=2).max()))
        self.opposing = np.ascontiguousarray(cand[:, :, :k])

        # Successor through the first exit in the order straight, left, right, back.
        order = np.stack([(heading + d) % 4 for d in (0, 3, 1, 2)], axis=1)
        ordered = np.take_along_axis(g.successor, order, axis=1)
        has = ordered >= 0
        first = ordered[np.arange(n), np.argmax(has, axis=1)]
        first = np.where(has.any(axis=1), first, n)
        self.first_succ = np.concatenate([first, [n]])


_SEGMENT_TABLES: "weakref.WeakKeyDictionary[RailGraph, SegmentTable]" = weakref.WeakKeyDictionary()


def segment_table(graph: RailGraph) -> SegmentTable:
    """The (cached) :class:`SegmentTable` of a rail graph."""
    table = _SEGMENT_TABLES.get(graph)
    if table is None:
        table = SegmentTable(graph)
        _SEGMENT_TABLES[graph] = table
    return table


# --------------------------------------------------------------------------------- dynamic context
class _Context:
    """Per-timestep occupancy and predicted paths (rebuilt when the simulator's state changes)."""

    __slots__ = ("key", "pos", "occ_train", "occ_state", "deadlocked", "in_malf", "malf_left", "tstate",
                 "now", "first_time", "horizon")

    def __init__(self, key, pos, occ_train, occ_state, deadlocked, in_malf, malf_left, tstate, now):
        self.key = key
        self.pos = pos
        self.occ_train = occ_train
        self.occ_state = occ_state
        self.deadlocked = deadlocked
        self.in_malf = in_malf
        self.malf_left = malf_left
        self.tstate = tstate
        self.now = now
        self.first_time: Optional[np.ndarray] = None
        self.horizon = 0


class _Segments:
    """Gathered segments of a batch of branches."""

    __slots__ = ("exists", "length", "states", "cells", "valid", "has_target", "end", "occ")


# ------------------------------------------------------------------------------------- the builder
class MapfObservation:
    """Builds the MAPF observation of trains of one :class:`~sb3_flatland.sim.simulator.Simulator`.

    Static tables (segments, per-target lookups) are built once here and stay valid across
    ``snapshot``/``restore`` of the simulator; the per-timestep occupancy is recomputed whenever the
    simulator's dynamic state changes.
    """

    N_FEATURES = N_FEATURES
    N_ROWS = N_ROWS

    def __init__(self, sim, layout: str = "paper") -> None:
        if layout not in MAPF_LAYOUTS:
            from sb3_flatland.errors import UnknownNameError

            raise UnknownNameError(f"unknown MAPF layout {layout!r}; known: {', '.join(MAPF_LAYOUTS)}")
        self.layout = layout
        # The plan layout's rows 0-2 are look_through's; its plan row is added by the routing view's builder.
        self._look_through = layout in ("look_through", PLAN_LAYOUT)
        self.sim = sim
        g = sim.graph
        self.graph = g
        self.seg = segment_table(g)
        n_states, n_cells = self.seg.n_states, self.seg.n_cells
        self.n_states, self.n_cells = n_states, n_cells
        self.n_trains = int(sim.n_trains)
        self.dist_norm = float(2 * (g.width + g.height))
        self.t_max = float(sim.max_episode_steps)
        big = 4.0 * self.dist_norm

        n_t = sim.dist.shape[0]
        dist = sim.dist.astype(np.float64)
        dist[sim.dist >= UNREACHABLE] = np.inf
        dist = np.concatenate([dist, np.full((n_t, 1), np.inf)], axis=1)
        #: float64 ``[n_targets, n_states + 1]`` cells to target, unreachable = inf.
        self._dist = dist
        self._distc = np.minimum(dist, big)  # capped: finite arithmetic
        sentinel = np.full((n_t, 1), n_states, dtype=np.int64)
        planned = np.where(sim.planned_next >= 0, sim.planned_next, n_states)
        #: Planned successor for predicted paths (sentinel when none).
        self._planned = np.concatenate([planned, sentinel], axis=1)
        #: First state of the planned branch: planned successor, else the first exit's successor.
        self._branch_p = np.where(self._planned < n_states, self._planned, self.seg.first_succ[None, :])
        alt = np.where((sim.alt_next >= 0) & g.is_decision[None, :], sim.alt_next, n_states)
        self._branch_a = np.concatenate([alt, sentinel], axis=1)
        is_target = np.zeros((n_t, n_cells + 1), dtype=bool)
        for i in range(n_t):
            tgt = np.flatnonzero(sim.dist[i] == 0)
            is_target[i, tgt // 4] = True
        self._is_target = is_target
        self._is_decision = np.concatenate([g.is_decision, [False]])
        self._t_idx = np.asarray(sim.target_index, dtype=np.int64)
        self._steps_per_cell = np.asarray(sim.steps_per_cell, dtype=np.float64)
        self._speed = np.asarray(sim.speeds, dtype=np.float64)
        self._latest = np.asarray(sim.latest_arrival, dtype=np.float64)
        self._min_travel = np.asarray(sim.min_travel_time, dtype=np.float64)
        self._start = np.asarray(sim.start_state, dtype=np.int64)
        self.space = mapf_space()
        self._ctx: Optional[_Context] = None

    # ---------------------------------------------------------------- public
    def train_vectors(self, handles) -> np.ndarray:
        """float32 ``[len(handles), 53]``: each train's own view (off the map: from its start state)."""
        handles = np.asarray(handles, dtype=np.int64).reshape(-1)
        vec, _ = self._vectors(self._context(), handles)
        return vec

    def build(self, handles) -> np.ndarray:
        """float32 ``[len(handles), 3, 53]``: own vector and those of the first trains met on each branch."""
        handles = np.asarray(handles, dtype=np.int64).reshape(-1)
        m = handles.size
        out = np.zeros((m, N_ROWS, N_FEATURES), dtype=np.float32)
        if m == 0:
            return out
        ctx = self._context()
        n = self.n_trains
        lookup = np.full(n + 1, -1, dtype=np.int64)
        lookup[handles] = np.arange(m)
        # One _vectors pass (its cost is per call, not per train, at these sizes) covers the deciding trains and those
        # they meet. Those met are trains on the map: when all of them are deciding (the conflict graph), the pass
        # over the deciding trains is all; otherwise the trains met are found first, without building any vector.
        if (lookup[np.flatnonzero(ctx.pos >= 0)] >= 0).all():
            vec, met = self._vectors(ctx, handles)
        else:
            met = self._met(ctx, handles)
            need = np.unique(met[met < n])
            extra = need[lookup[need] < 0]
            lookup[extra] = m + np.arange(extra.size)
            vec, _ = self._vectors(ctx, np.concatenate([handles, extra]) if extra.size else handles)
        out[:, 0] = vec[:m]
        table = np.concatenate([vec, np.zeros((1, N_FEATURES), dtype=np.float32)], axis=0)
        lookup[n] = table.shape[0] - 1  # no train met: zero row
        out[:, 1:] = table[lookup[met]]
        return out

    def build_one(self, handle: int) -> np.ndarray:
        """float32 ``[3, 53]``: :meth:`build` of one train."""
        return self.build(np.array([handle]))[0]

    # ------------------------------------------------------------- dynamic
    def _context(self) -> _Context:
        sim = self.sim
        pos = np.asarray(sim.positions, dtype=np.int64)
        tstate = np.asarray(sim.train_states, dtype=np.int64)
        dead = np.asarray(sim.deadlock_step) >= 0
        in_malf = np.asarray(sim.in_malfunction, dtype=bool)
        malf_left = np.asarray(sim.malfunction_remaining(), dtype=np.int64)
        now = int(sim.elapsed_steps)
        key = (now, pos.tobytes(), tstate.tobytes(), dead.tobytes(), in_malf.tobytes(), malf_left.tobytes())
        ctx = self._ctx
        if ctx is not None and ctx.key == key:
            return ctx
        n = self.n_trains
        onmap = np.flatnonzero(pos >= 0)
        occ_train = np.full(self.n_cells + 1, n, dtype=np.int64)
        occ_state = np.full(self.n_cells + 1, self.n_states, dtype=np.int64)
        occ_train[pos[onmap] // 4] = onmap
        occ_state[pos[onmap] // 4] = pos[onmap]
        ctx = _Context(
            key, pos, occ_train, occ_state,
            np.concatenate([dead, [False]]), np.concatenate([in_malf, [False]]), malf_left, tstate, now,
        )
        self._ctx = ctx
        return ctx

    def _first_time(self, ctx: _Context, horizon: int) -> np.ndarray:
        """int16 ``[n_states + 1, n]``: cells ahead (1..horizon) at which each on-map train's planned path
        is in each state; ``_BIG_T`` if not within the horizon. A planned (shortest) path never repeats a
        state (the distance strictly decreases), so each (state, train) is written at most once."""
        if ctx.first_time is not None and ctx.horizon >= horizon:
            return ctx.first_time
        n, ns = self.n_trains, self.n_states
        ft = np.full((ns + 1, n), _BIG_T, dtype=np.int16)
        onmap = np.flatnonzero(ctx.pos >= 0)
        if onmap.size:
            t = self._t_idx[onmap]
            cur = ctx.pos[onmap]
            planned = self._planned
            steps = []
            for _ in range(horizon):
                cur = planned[t, cur]
                steps.append(cur)
            path = np.stack(steps, axis=0)  # [horizon, m]
            ks = np.broadcast_to(np.arange(1, horizon + 1, dtype=np.int16)[:, None], path.shape)
            ft[path, np.broadcast_to(onmap[None, :], path.shape)] = ks
            ft[ns] = _BIG_T
        ctx.first_time = ft
        ctx.horizon = horizon
        return ft

    # ------------------------------------------------------------ segments
    def _segments(self, ctx: _Context, first: np.ndarray, tgt: np.ndarray, own: np.ndarray) -> _Segments:
        seg = self.seg
        r = _Segments()
        length = seg.length[first]
        lb = max(1, int(length.max()) if length.size else 1)
        states = seg.states[first, :lb]
        cells = seg.cells[first, :lb]
        idx = np.arange(lb)
        valid = idx[None, :] < length[:, None]
        hit = self._is_target[tgt[:, None], cells]  # padding cell is never a target
        has_target = hit.any(axis=1)
        length = np.where(has_target, np.argmax(hit, axis=1) + 1, length)
        valid = idx[None, :] < length[:, None]
        occ = ctx.occ_train[cells]
        occ = np.where(valid & (occ != own[:, None]), occ, self.n_trains)
        r.exists = length > 0
        r.length = length
        r.states = states
        r.cells = cells
        r.valid = valid
        r.has_target = has_target
        r.end = np.where(r.exists, states[np.arange(first.size), np.maximum(length - 1, 0)], self.n_states)
        r.occ = occ
        return r

    # ------------------------------------------------------------- vectors
    def _where(self, ctx: _Context, handles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(done, on map, state, target row), ``[m]`` each: a train's state is its position, off the map its start
        state, once done the padding state."""
        pos = ctx.pos[handles]
        done = ctx.tstate[handles] == _DONE
        onmap = pos >= 0
        s = np.where(done, self.n_states, np.where(onmap, pos, self._start[handles]))
        return done, onmap, s, self._t_idx[handles]

    def _branches(self, ctx: _Context, handles: np.ndarray, s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, Optional[np.ndarray], _Segments]:
        """The depth-1 branches ``[planned x m, alternative x m]``: their first states, (look-through layout) which
        alternatives are the planned track beyond the planned segment, and their segments."""
        m = handles.size
        ns = self.n_states
        first = np.concatenate([self._branch_p[t, s], self._branch_a[t, s]])
        through = None
        if self._look_through:
            # No alternative (a holding decision before a junction, mostly): the second half describes the
            # planned track beyond the end of the planned segment instead, the section a held train protects.
            bp = self._segments(ctx, first[:m], t, handles)
            go_p = bp.exists & ~bp.has_target
            beyond = self._branch_p[t, np.where(go_p, bp.end, ns)]
            through = (first[m:] >= ns) & go_p & (beyond < ns)
            first[m:] = np.where(through, beyond, first[m:])
        b = self._segments(ctx, first, np.concatenate([t, t]), np.concatenate([handles, handles]))
        return first, through, b

    def _first_met(self, b: _Segments) -> np.ndarray:
        """int64 ``[nb]``: the first train on each branch segment (``n_trains``: none, or no branch)."""
        n = self.n_trains
        present = b.occ < n
        met = np.where(present.any(axis=1), b.occ[np.arange(present.shape[0]), np.argmax(present, axis=1)], n)
        met[~b.exists] = n
        return met

    def _met(self, ctx: _Context, handles: np.ndarray) -> np.ndarray:
        """int64 ``[m, 2]``: the first trains met on the planned and alternative branches (``n_trains`` = none),
        as :meth:`_vectors` returns them, without building any vector."""
        done, _, s, t = self._where(ctx, handles)
        met = self._first_met(self._branches(ctx, handles, s, t)[2]).reshape(2, -1).T.copy()
        met[done] = self.n_trains
        return met

    def _vectors(self, ctx: _Context, handles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Own vectors ``[m, 53]`` and first trains met ``[m, 2]`` (``n_trains`` = none)."""
        m = handles.size
        n = self.n_trains
        ns = self.n_states
        D = self.dist_norm
        out = np.zeros((m, N_FEATURES), dtype=np.float64)
        met = np.full((m, 2), n, dtype=np.int64)
        if m == 0:
            return out.astype(np.float32), met
        done, onmap, s, t = self._where(ctx, handles)

        # ---- A: the train
        d_own = self._dist[t, s]
        reach = np.isfinite(d_own)
        out[:, 0] = 1.0
        out[:, 1] = self._speed[handles]
        out[:, 2] = np.minimum(np.where(reach, d_own, D) / D, 1.0)
        travel = np.where(onmap, self._distc[t, s] * self._steps_per_cell[handles], self._min_travel[handles])
        slack = (self._latest[handles] - ctx.now - travel) / self.t_max
        out[:, 3] = np.where(reach, np.clip(slack, -1.0, 1.0), -1.0)
        out[:, 4] = max(0.0, (self.t_max - ctx.now) / self.t_max)
        out[:, 5] = ctx.in_malf[handles]
        out[:, 6] = np.minimum(ctx.malf_left[handles] / MALFUNCTION_NORM, 1.0)
        out[:, 7] = self._is_decision[s]
        out[:, 8] = ctx.tstate[handles] == _STOPPED

        # ---- B: depth-1 branches, batched as [planned x m, alternative x m]
        first, through, b = self._branches(ctx, handles, s, t)
        t2 = np.concatenate([t, t])
        own2 = np.concatenate([handles, handles])
        nb = first.size
        rows = np.arange(nb)
        ex = b.exists
        occ = b.occ
        present = occ < n
        ostate = ctx.occ_state[b.cells]
        same = present & (ostate == b.states)
        opp = present & self.seg.opp_mask[b.states, ostate % 4]
        lb = b.states.shape[1]

        def first_dist(mask):
            anyv = mask.any(axis=1)
            return np.where(anyv, np.minimum((np.argmax(mask, axis=1) + 1) / D, 1.0), 1.0)

        d_branch = 1.0 + self._distc[t2, first]
        d_plan = np.concatenate([d_branch[:m], d_branch[:m]])
        feats = np.zeros((nb, 14), dtype=np.float64)
        feats[:, 0] = 1.0
        feats[:m, 1] = 1.0
        if self._look_through:
            feats[m:, 1] = through  # the look-through half lies on the planned path
        feats[:, 2] = np.minimum(b.length / D, 1.0)
        feats[:, 3] = np.minimum(d_branch / D, 1.0)
        feats[:, 4] = np.clip((d_branch - d_plan) / D, 0.0, 1.0)
        feats[:, 5] = b.has_target
        feats[:, 6] = np.minimum(same.sum(axis=1) / COUNT_NORM, 1.0)
        feats[:, 7] = np.minimum(opp.sum(axis=1) / COUNT_NORM, 1.0)
        feats[:, 8] = first_dist(opp)
        feats[:, 9] = first_dist(same)
        met_b = self._first_met(b)
        feats[:, 10] = ctx.in_malf[met_b]
        feats[:, 11] = ctx.deadlocked[occ].any(axis=1)
        feats[:, 12] = self._is_decision[b.end] & ~b.has_target

        # Predicted conflicts: other on-map trains whose planned path (1..2L cells ahead) is in an
        # opposing state of a segment cell.
        if ex.any() and (ctx.pos >= 0).any():
            horizon = 2 * int(b.length.max())
            ft = self._first_time(ctx, horizon)
            opp_states = self.seg.opposing[first, :lb]  # [nb, lb, K]
            opp_states = np.where(b.valid[:, :, None], opp_states, ns)
            tmin = ft[opp_states.reshape(nb, -1)].min(axis=1)  # [nb, n]
            hits = tmin <= (2 * b.length)[:, None]
            hits[rows, own2] = False
            feats[:, 13] = np.minimum(hits.sum(axis=1) / COUNT_NORM, 1.0)
        feats[~ex] = 0.0
        out[:, 9:23] = feats[:m]
        out[:, 23:37] = feats[m:]
        met[:, 0] = met_b[:m]
        met[:, 1] = met_b[m:]

        # ---- C: depth-2 sub-branches [pp, pa, ap, aa] x m
        go = ex & ~b.has_target
        end = np.where(go, b.end, ns)
        sub_first = np.concatenate([
            self._branch_p[t, end[:m]], self._branch_a[t, end[:m]],
            self._branch_p[t, end[m:]], self._branch_a[t, end[m:]],
        ])
        l1 = np.concatenate([b.length[:m], b.length[:m], b.length[m:], b.length[m:]]).astype(np.float64)
        t4 = np.concatenate([t, t, t, t])
        own4 = np.concatenate([handles] * 4)
        c = self._segments(ctx, sub_first, t4, own4)
        sub = np.zeros((4 * m, 4), dtype=np.float64)
        sub[:, 0] = 1.0
        sub[:, 1] = ctx.deadlocked[c.occ].any(axis=1)
        sub[:, 2] = np.minimum(c.length / D, 1.0)
        sub[:, 3] = np.minimum((l1 + 1.0 + self._distc[t4, sub_first]) / D, 1.0)
        sub[~c.exists] = 0.0
        for k, off in enumerate(SUB_OFFSETS):
            out[:, off:off + 4] = sub[k * m:(k + 1) * m]

        out[done] = 0.0
        met[done] = n
        return out.astype(np.float32), met
