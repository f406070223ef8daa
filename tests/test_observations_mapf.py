"""Tests of the MAPF (routing) observation on hand-made rails (exact values) and on seeded levels.

On the passing loop (see ``tests/rails.py``) ``D = 2 * (8 + 2) = 20``: a distance of ``k`` cells is
the feature value ``k / 20``; train counts are ``n / 10``.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.observations import MAPF_FEATURES, MapfObservation
from sb3_flatland.analysis.observation_cost import mapf_observation_cost
from sb3_flatland.observations import mapf
from sb3_flatland.observations.mapf import FEATURE_INDEX, N_FEATURES, N_ROWS, segment_table
from sb3_flatland.sim.decisions import DecisionKind, RoutingAction
from sb3_flatland.sim.rail_graph import UNREACHABLE
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.sim.options import SimOptions

#: These tests describe the paper's decision set (branch choices only); holding decisions: tests/test_decision_sets.py.
PAPER = "decision_points"

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, N, S, W, Train, build_env  # noqa: E402

F = FEATURE_INDEX
D_LOOP = 20.0


def where(sim):
    return [sim.graph.state_of(s) if s >= 0 else None for s in sim.positions]


def feats(vec: np.ndarray) -> dict[str, float]:
    """Non-zero features of one vector by name (float32 values compared exactly below)."""
    return {name: float(x) for (name, _), x in zip(MAPF_FEATURES, vec) if x != 0}


def f32(x: float) -> float:
    return float(np.float32(x))


def expect(d: dict[str, float]) -> dict[str, float]:
    return {k: f32(v) for k, v in d.items()}


# --------------------------------------------------------------------------------------- metadata
def test_feature_list_and_docstring():
    assert MapfObservation.N_FEATURES == N_FEATURES == len(MAPF_FEATURES) == 53
    assert MapfObservation.N_ROWS == N_ROWS == 3
    names = [n for n, _ in MAPF_FEATURES]
    assert len(set(names)) == 53 and names[0] == "present"
    assert all(isinstance(d, str) and d for _, d in MAPF_FEATURES)
    assert names[9:11] == ["planned_exists", "planned_is_shortest"]
    assert names[23:25] == ["alt_exists", "alt_is_shortest"]
    assert names[37] == "planned_planned_exists" and names[49] == "alt_alt_exists" and names[52] == "alt_alt_travel_cost"
    doc = mapf.__doc__
    assert mapf.feature_table() in doc
    rows = [line.split("|")[1:-1] for line in doc.splitlines() if line.startswith("| ") and "`" in line]
    assert [(int(i), n.strip().strip("`")) for i, n, _, _ in rows] == list(enumerate(names))
    for (_, desc), (_, _, meaning, norm) in zip(MAPF_FEATURES, rows):
        assert desc == f"{meaning.strip()} [{norm.strip()}]"


def test_space_bounds():
    sim = Simulator(build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 30), options=SimOptions(PAPER))
    space = MapfObservation(sim).space
    assert space.shape == (3, 53) and space.dtype == np.float32
    low = np.zeros((3, 53), dtype=np.float32)
    low[:, F["slack"]] = -1
    np.testing.assert_array_equal(space.low, low)
    np.testing.assert_array_equal(space.high, np.ones((3, 53), dtype=np.float32))
    assert mapf.mapf_space() == space  # map-independent


# ------------------------------------------------------------------------------ static segments
def test_static_segments_of_the_passing_loop():
    env = build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 30)
    sim = Simulator(env, options=SimOptions(PAPER))
    seg = segment_table(sim.graph)
    assert segment_table(sim.graph) is seg  # cached per graph
    st = sim.graph.state_id

    def segment(state):
        s = st(state)
        return [sim.graph.state_of(x) for x in seg.states[s, : seg.length[s]]]

    # Main line from S to M and the siding: both end at the switch cell M.
    assert segment(((1, 3), E)) == [((1, 3), E), ((1, 4), E), ((1, 5), E)]
    assert segment(((0, 2), N)) == [((0, 2), N), ((0, 3), E), ((0, 4), E), ((0, 5), E), ((1, 5), S)]
    # A state in a switch cell is a segment of its own; a dead end ends a segment (after reversing
    # the next segment runs back).
    assert segment(((1, 2), E)) == [((1, 2), E)]
    assert segment(((1, 6), E)) == [((1, 6), E), ((1, 7), E)]
    assert segment(((1, 1), W)) == [((1, 1), W), ((1, 0), W)]
    assert segment(((1, 4), W)) == [((1, 4), W), ((1, 3), W), ((1, 2), W)]
    # Opposing headings: on the main line the reverse heading; at S, heading E runs against a
    # train entering S from the siding (heading S) and heading W does not.
    assert seg.opp_mask[st(((1, 3), E))].tolist() == [False, False, False, True]
    assert seg.opp_mask[st(((1, 2), S))].tolist() == [False, True, False, False]
    assert seg.opp_mask[seg.n_states].tolist() == [False] * 4
    assert seg.length[seg.n_states] == 0


def test_static_segments_of_a_ring_stop_before_coming_back():
    env = build_env(rails.ring(), [Train((0, 1), E, (2, 1))], 30)
    sim = Simulator(env, options=SimOptions(PAPER))
    seg = segment_table(sim.graph)
    valid = np.flatnonzero(sim.graph.valid)
    assert valid.size == 16
    assert seg.length[valid].tolist() == [8] * 16
    for s in valid:
        assert len(set(seg.states[s, :8].tolist())) == 8


# --------------------------------------------------------------------------- passing-loop scenes
def at_switch(trains, t_max=30, **kw) -> Simulator:
    """Simulator stepped (dispatching everyone) until train 0 is asked to route."""
    sim = Simulator(build_env(rails.passing_loop(), trains, t_max, **kw), options=SimOptions(PAPER))
    for _ in range(20):
        if any(d.handle == 0 and d.kind == DecisionKind.ROUTING for d in sim.pending):
            return sim
        sim.step({d.handle: 0 for d in sim.pending})
    raise AssertionError("train 0 never reached a decision")


ALONE_AT_S = expect({
    "present": 1, "speed": 1, "dist_target": 4 / D_LOOP, "slack": (20 - 3 - 4) / 30, "time_left": 27 / 30,
    "at_decision": 1,
    # planned branch: the main line, 3 cells to M; 4 cells to the target (1, 6)
    "planned_exists": 1, "planned_is_shortest": 1, "planned_seg_len": 3 / D_LOOP, "planned_dist_target": 4 / D_LOOP,
    "planned_dist_opposing": 1, "planned_dist_same": 1,
    # alternative: the siding, 5 cells to M, 2 cells longer
    "alt_exists": 1, "alt_seg_len": 5 / D_LOOP, "alt_dist_target": 6 / D_LOOP, "alt_extra_cost": 2 / D_LOOP,
    "alt_dist_opposing": 1, "alt_dist_same": 1,
    # depth 2 at M (heading east, no choice there): one cell to the target (1, 6)
    "planned_planned_exists": 1, "planned_planned_seg_len": 1 / D_LOOP, "planned_planned_travel_cost": 4 / D_LOOP,
    "alt_planned_exists": 1, "alt_planned_seg_len": 1 / D_LOOP, "alt_planned_travel_cost": 6 / D_LOOP,
})


def test_single_train_at_the_switch():
    sim = at_switch([Train((1, 1), E, (1, 6), latest_arrival=20)])
    assert sim.elapsed_steps == 3 and where(sim) == [((1, 2), E)]
    obs = MapfObservation(sim)
    x = obs.build([0])
    assert x.shape == (1, 3, 53) and x.dtype == np.float32
    assert feats(x[0, 0]) == ALONE_AT_S
    assert not x[0, 1:].any()  # nobody met: zero rows
    np.testing.assert_array_equal(obs.build_one(0), x[0])
    np.testing.assert_array_equal(obs.train_vectors(np.array([0])), x[:, 0])
    assert obs.space.contains(x[0])


def test_opposing_train_on_the_siding_is_row_2():
    # Train 1 starts on the siding heading west (towards S), target (1, 1).
    sim = at_switch([Train((1, 1), E, (1, 6), latest_arrival=20), Train((0, 4), W, (1, 1), latest_arrival=20)])
    assert where(sim) == [((1, 2), E), ((0, 3), W)]
    obs = MapfObservation(sim)
    x = obs.build([0])[0]
    want = dict(ALONE_AT_S)
    # On the siding's 2nd cell, running against train 0; its planned path enters the siding against
    # train 0 too (a predicted conflict). Nothing on the main line.
    want.update(expect({"alt_n_opposing": 0.1, "alt_dist_opposing": 2 / D_LOOP, "alt_n_predicted_conflicts": 0.1}))
    assert feats(x[0]) == want
    assert not x[1].any()
    np.testing.assert_array_equal(x[2], obs.train_vectors([1])[0])
    # Train 1's own view: 2 cells to S, where it meets train 0 head-on (heading east at S it could
    # turn into the siding); then its target (1, 1).
    assert feats(x[2]) == expect({
        "present": 1, "speed": 1, "dist_target": 3 / D_LOOP, "slack": (20 - 3 - 3) / 30, "time_left": 27 / 30,
        "planned_exists": 1, "planned_is_shortest": 1, "planned_seg_len": 2 / D_LOOP,
        "planned_dist_target": 3 / D_LOOP, "planned_n_opposing": 0.1, "planned_dist_opposing": 2 / D_LOOP,
        "planned_dist_same": 1,
        "planned_planned_exists": 1, "planned_planned_seg_len": 1 / D_LOOP, "planned_planned_travel_cost": 3 / D_LOOP,
    })
    # Train 1 sees train 0 as the first train met on its planned branch.
    y = obs.build([1])[0]
    np.testing.assert_array_equal(y[0], x[2])
    np.testing.assert_array_equal(y[1], x[0])
    assert not y[2].any()


def test_same_direction_train_ahead_is_row_1():
    sim = at_switch([Train((1, 1), E, (1, 6), latest_arrival=20), Train((1, 3), E, (1, 6), latest_arrival=20)])
    assert where(sim) == [((1, 2), E), ((1, 4), E)]
    obs = MapfObservation(sim)
    x = obs.build([0])[0]
    want = dict(ALONE_AT_S)
    want.update(expect({"planned_n_same": 0.1, "planned_dist_same": 2 / D_LOOP}))
    assert feats(x[0]) == want
    np.testing.assert_array_equal(x[1], obs.train_vectors([1])[0])
    assert not x[2].any()
    assert feats(x[1]) == expect({
        "present": 1, "speed": 1, "dist_target": 2 / D_LOOP, "slack": (20 - 3 - 2) / 30, "time_left": 27 / 30,
        "planned_exists": 1, "planned_is_shortest": 1, "planned_seg_len": 1 / D_LOOP,
        "planned_dist_target": 2 / D_LOOP, "planned_dist_opposing": 1, "planned_dist_same": 1,
        "planned_planned_exists": 1, "planned_planned_seg_len": 1 / D_LOOP, "planned_planned_travel_cost": 2 / D_LOOP,
    })


def test_malfunctioning_train_ahead():
    # Train 1 breaks down at step 3 right in front of train 0 (which stands at S).
    sim = at_switch(
        [Train((1, 1), E, (1, 6), latest_arrival=20), Train((1, 3), E, (1, 6), latest_arrival=20)],
        malfunctions={(3, 1): 6},
    )
    assert where(sim) == [((1, 2), E), ((1, 3), E)]
    left = int(sim.malfunction_remaining()[1])
    assert sim.in_malfunction.tolist() == [False, True] and left > 0
    x = MapfObservation(sim).build([0])[0]
    f = feats(x[0])
    assert f["planned_met_malfunction"] == 1 and f["planned_dist_same"] == f32(1 / D_LOOP)
    assert "alt_met_malfunction" not in f
    g = feats(x[1])
    assert g["malfunction"] == 1 and g["malfunction_left"] == f32(left / 50)


def deadlock_scene(skip_steps: bool) -> Simulator:
    """Trains 0 (heading E) and 1 (heading W) meet head-on between S and M at step 2; train 2 follows."""
    trains = [
        Train((1, 3), E, (1, 6)),
        Train((1, 4), W, (1, 1)),
        Train((1, 1), E, (1, 6), earliest_departure=2),
    ]
    return Simulator(build_env(rails.passing_loop(), trains, 30), skip_steps=skip_steps, options=SimOptions(PAPER))


def test_deadlocked_pair_on_the_branch_and_at_depth_2():
    sim = deadlock_scene(skip_steps=False)
    sim.step({})
    sim.step({0: 0, 1: 0})  # step 2: trains 0 and 1 on the map, stuck head-on
    assert sim.deadlock_step.tolist() == [2, 2, -1]
    sim.step({2: 0})  # step 3: train 2 on (1, 1), facing S
    assert where(sim)[2] == ((1, 1), E)
    obs = MapfObservation(sim)
    v = feats(obs.train_vectors([2])[0])
    # Depth 1: the one cell S (a decision state); depth 2: the main line (deadlock) and the siding.
    assert v["planned_seg_len"] == f32(1 / D_LOOP) and v["planned_ends_at_decision"] == 1
    assert v["planned_planned_deadlock"] == 1 and v["planned_planned_seg_len"] == f32(3 / D_LOOP)
    assert v["planned_alt_exists"] == 1 and "planned_alt_deadlock" not in v
    assert v["planned_alt_seg_len"] == f32(5 / D_LOOP)
    assert v["planned_alt_travel_cost"] == f32((1 + 1 + 5) / D_LOOP)
    sim.step({})  # step 4: train 2 at S
    assert where(sim)[2] == ((1, 2), E) and [d.handle for d in sim.pending] == [2]
    x = obs.build([2])[0]
    f = feats(x[0])
    assert f["planned_deadlock"] == 1 and "alt_deadlock" not in f
    assert f["planned_n_same"] == f32(0.1) and f["planned_n_opposing"] == f32(0.1)
    assert f["planned_dist_same"] == f32(1 / D_LOOP) and f["planned_dist_opposing"] == f32(2 / D_LOOP)
    # Train 1 (heading W) plans to run the whole main line against train 2.
    assert f["planned_n_predicted_conflicts"] == f32(0.1)
    np.testing.assert_array_equal(x[1], obs.train_vectors([0])[0])  # train 0 is met first
    assert not x[2].any()
    # Each deadlocked train sees the other one as deadlocked, head-on, one cell ahead.
    for h, other in ((0, 1), (1, 0)):
        y = obs.build([h])[0]
        g = feats(y[0])
        assert g["planned_deadlock"] == 1 and g["planned_dist_opposing"] == f32(1 / D_LOOP)
        np.testing.assert_array_equal(y[1], obs.train_vectors([other])[0])


def test_depth_2_at_m_and_off_map_view_from_the_start_state():
    # Heading west from (1, 6): the next cell M is a decision; behind it the main line and the siding.
    sim = Simulator(build_env(rails.passing_loop(), [Train((1, 6), W, (1, 1), latest_arrival=20)], 30), skip_steps=False, options=SimOptions(PAPER))
    obs = MapfObservation(sim)
    off = obs.train_vectors([0])[0]  # step 0, off the map
    assert where(sim) == [None]
    want = expect({
        "present": 1, "speed": 1, "dist_target": 5 / D_LOOP, "slack": (20 - 0 - 6) / 30, "time_left": 1,
        "planned_exists": 1, "planned_is_shortest": 1, "planned_seg_len": 1 / D_LOOP, "planned_dist_target": 5 / D_LOOP,
        "planned_dist_opposing": 1, "planned_dist_same": 1, "planned_ends_at_decision": 1,
        "planned_planned_exists": 1, "planned_planned_seg_len": 3 / D_LOOP, "planned_planned_travel_cost": 5 / D_LOOP,
        "planned_alt_exists": 1, "planned_alt_seg_len": 5 / D_LOOP, "planned_alt_travel_cost": 7 / D_LOOP,
    })
    assert feats(off) == want
    x = obs.build([0])[0]
    np.testing.assert_array_equal(x[0], off)
    assert not x[1:].any()
    sim.step({})
    sim.step({0: 0})  # on the map at step 2, still on its start state
    assert where(sim) == [((1, 6), W)]
    on = obs.train_vectors([0])[0]
    want.update(expect({"slack": (20 - 2 - 5) / 30, "time_left": 28 / 30}))
    assert feats(on) == want


def test_stopped_train_and_arrived_train():
    sim = at_switch([Train((1, 1), E, (1, 6), latest_arrival=20)])
    obs = MapfObservation(sim)
    assert obs.train_vectors([0])[0, F["stopped"]] == 0
    sim.step({0: RoutingAction.STOP})
    assert sim.train_states.tolist() == [int(TrainState.STOPPED)]
    v = obs.train_vectors([0])[0]
    assert v[F["stopped"]] == 1 and v[F["at_decision"]] == 1 and v[F["time_left"]] == f32(26 / 30)
    while not sim.done:
        sim.step({d.handle: 0 for d in sim.pending})
    assert sim.train_states.tolist() == [int(TrainState.DONE)]
    assert not obs.build([0]).any()  # an arrived train has no vector


def test_no_alternative_and_unreachable_branch():
    # trap_spur: at S the branch cannot reach the target, so it is no alternative (row 2 and block zero).
    sim = Simulator(build_env(rails.trap_spur(), [Train((3, 1), E, (3, 6))], 30), options=SimOptions(PAPER))
    sim.step({0: 0})
    assert where(sim) == [((3, 2), E)]
    x = MapfObservation(sim).build([0])[0]
    assert not x[0, 23:37].any() and not x[0, 45:53].any() and not x[2].any()
    f = feats(x[0])
    assert f["planned_seg_len"] == f32(4 / 24) and f["planned_target_on_seg"] == 1
    assert "planned_planned_exists" not in f  # the segment ends at the target: no depth 2


def test_unreachable_target_gives_worst_values():
    # On the trap's ring (clockwise) the target can never be reached.
    sim = Simulator(build_env(rails.trap_spur(), [Train((3, 1), E, (3, 6)), Train((0, 3), E, (3, 6))], 30), options=SimOptions(PAPER))
    obs = MapfObservation(sim)
    assert sim.dist[sim.target_index[1], sim.start_state[1]] == UNREACHABLE
    v = feats(obs.train_vectors([1])[0])
    assert v["dist_target"] == 1 and v["slack"] == -1 and v["planned_dist_target"] == 1
    assert obs.space.contains(obs.build([0, 1])[1])


# ------------------------------------------------------------------------------- seeded levels
def reference_vector(sim: Simulator, obs: MapfObservation, h: int) -> np.ndarray:
    """Plain-Python implementation of the feature definitions (for one train), to check the batched one."""
    g = sim.graph
    D, T = obs.dist_norm, float(sim.max_episode_steps)
    v = np.zeros(53)
    tstate = sim.train_states
    if tstate[h] == int(TrainState.DONE):
        return v
    pos = sim.positions
    onmap = pos[h] >= 0
    s = int(pos[h]) if onmap else int(sim.start_state[h])
    t = sim.target_index[h]
    dist = sim.dist[t].astype(float)
    dist[sim.dist[t] >= UNREACHABLE] = np.inf
    tcells = set((np.flatnonzero(sim.dist[t] == 0) // 4).tolist())
    occ = {int(p) // 4: (j, int(p)) for j, p in enumerate(pos) if p >= 0 and j != h}
    dead = sim.deadlock_step >= 0
    malf = sim.in_malfunction
    switch_cell = g.is_decision.reshape(-1, 4).any(axis=1)
    now = sim.elapsed_steps
    cap = lambda x: min(x, 4 * D)  # noqa: E731

    v[0] = 1
    v[1] = sim.speeds[h]
    v[2] = min(dist[s] / D, 1) if np.isfinite(dist[s]) else 1
    travel = cap(dist[s]) * sim.steps_per_cell[h] if onmap else sim.min_travel_time[h]
    v[3] = np.clip((sim.latest_arrival[h] - now - travel) / T, -1, 1) if np.isfinite(dist[s]) else -1
    v[4] = (T - now) / T
    v[5] = malf[h]
    v[6] = min(sim.malfunction_remaining()[h] / 50, 1)
    v[7] = g.is_decision[s]
    v[8] = tstate[h] == int(TrainState.STOPPED)

    def branches(state):
        p = int(sim.planned_next[t, state])
        if p < 0:
            order = [(state % 4 + d) % 4 for d in (0, 3, 1, 2)]
            p = next((int(g.successor[state, e]) for e in order if g.successor[state, e] >= 0), -1)
        a = int(sim.alt_next[t, state]) if g.is_decision[state] else -1
        return p, a

    def segment(first):
        states = [first]
        cur = first
        while True:
            if cur // 4 in tcells:
                return states, True
            ex = np.flatnonzero(g.exits[cur])
            if switch_cell[cur // 4] or len(ex) != 1 or ex[0] == (cur % 4 + 2) % 4:
                return states, False
            cur = int(g.successor[cur, ex[0]])
            if cur == first:
                return states, False
            states.append(cur)

    def opposing(seg_state, other_state):
        hh = seg_state % 4
        oh = other_state % 4
        return oh != hh and g.exits[(seg_state // 4) * 4 + oh, (hh + 2) % 4]

    paths = {}
    for j in range(sim.n_trains):
        if pos[j] >= 0 and j != h:
            paths[j] = sim.planned_path(j)[1:]

    p, a = branches(s)
    d_plan = 1 + cap(dist[p])
    for b, (first, off) in enumerate(((p, 9), (a, 23))):
        if first < 0:
            continue
        states, hit = segment(first)
        L = len(states)
        d_b = 1 + cap(dist[first])
        same = [i for i, x in enumerate(states) if x // 4 in occ and occ[x // 4][1] == x]
        opp = [i for i, x in enumerate(states) if x // 4 in occ and opposing(x, occ[x // 4][1])]
        met = [occ[x // 4][0] for x in states if x // 4 in occ]
        pred = 0
        for j, path in paths.items():
            if any(opposing(x, y) and y // 4 == x // 4 for y in path[: 2 * L] for x in states):
                pred += 1
        v[off: off + 14] = [
            1, b == 0, min(L / D, 1), min(d_b / D, 1), np.clip((d_b - d_plan) / D, 0, 1), hit,
            min(len(same) / 10, 1), min(len(opp) / 10, 1),
            min((opp[0] + 1) / D, 1) if opp else 1, min((same[0] + 1) / D, 1) if same else 1,
            bool(met) and malf[met[0]], any(dead[occ[x // 4][0]] for x in states if x // 4 in occ),
            g.is_decision[states[-1]] and not hit, min(pred / 10, 1),
        ]
        if hit:
            continue
        for k, sub_first in enumerate(branches(states[-1])):
            if sub_first < 0:
                continue
            sub, _ = segment(sub_first)
            o = 37 + 8 * b + 4 * k
            v[o: o + 4] = [
                1, any(dead[occ[x // 4][0]] for x in sub if x // 4 in occ), min(len(sub) / D, 1),
                min((L + 1 + cap(dist[sub_first])) / D, 1),
            ]
    return v


@pytest.mark.parametrize("level, seed", [(0, 1), (1, 2), (2, 3)])
def test_levels_match_the_reference_and_stay_in_bounds(level, seed):
    sim = Simulator.from_level(level, seed)
    obs = MapfObservation(sim)
    checked = 0
    for step in range(40):
        if sim.done:
            break
        routing = np.array([d.handle for d in sim.pending if d.kind == DecisionKind.ROUTING], dtype=np.int64)
        everyone = np.arange(sim.n_trains)
        x = obs.build(everyone)
        assert x.shape == (sim.n_trains, 3, 53) and x.dtype == np.float32
        assert all(obs.space.contains(xi) for xi in x)
        np.testing.assert_array_equal(x[:, 0], obs.train_vectors(everyone))
        if routing.size:
            np.testing.assert_array_equal(obs.build(routing), x[routing])
        if step % 4 == 0:
            for h in range(sim.n_trains):
                np.testing.assert_allclose(x[h, 0], reference_vector(sim, obs, h), atol=1e-6, err_msg=f"train {h}")
                checked += 1
        sim.step({d.handle: 0 for d in sim.pending})
    assert checked > 0


def test_determinism_and_snapshot_restore():
    sim = Simulator.from_level(2, 5)
    obs = MapfObservation(sim)
    for _ in range(8):
        sim.step({d.handle: 0 for d in sim.pending})
    everyone = np.arange(sim.n_trains)
    snap = sim.snapshot()
    before = obs.build(everyone)
    np.testing.assert_array_equal(obs.build(everyone), before)
    np.testing.assert_array_equal(MapfObservation(sim).build(everyone), before)  # a fresh builder agrees
    t_snap = sim.elapsed_steps
    for _ in range(5):
        if not sim.done:
            sim.step({d.handle: 0 for d in sim.pending})
    after = obs.build(everyone)
    assert sim.elapsed_steps > t_snap
    assert not np.array_equal(after, before)  # the steps moved trains: restoring has something to undo
    sim.restore(snap)
    assert sim.elapsed_steps == t_snap
    np.testing.assert_array_equal(obs.build(everyone), before)
    # A second simulator of the same level and seed, stepped the same way, sees the same arrays.
    other = Simulator.from_level(2, 5)
    for _ in range(8):
        other.step({d.handle: 0 for d in other.pending})
    np.testing.assert_array_equal(MapfObservation(other).build(everyone), before)


def test_empty_batch_and_bench_smoke():
    sim = Simulator.from_level(0, 0)
    obs = MapfObservation(sim)
    assert obs.build(np.array([], dtype=np.int64)).shape == (0, 3, 53)
    assert obs.train_vectors([]).shape == (0, 53)
    r = mapf_observation_cost(0, 0, max_decisions=3)
    assert r["timesteps"] == 3 and r["build_ms"] > 0 and r["raw_step_ms"] > 0


def test_look_through_layout_shows_the_track_beyond_the_junction_at_a_holding_decision():
    # Train 0 at (1, 1) heading east: a holding decision (signals) in the cell before the switch S, whose planned
    # segment is only S itself. Train 1 stands at M heading west, on the main line beyond S, against train 0.
    trains = [Train((1, 1), E, (1, 6), latest_arrival=20), Train((1, 5), W, (1, 0), latest_arrival=20)]
    sim = Simulator(build_env(rails.passing_loop(), trains, 30), options=SimOptions("signals"))
    sim.step({d.handle: 0 for d in sim.pending})  # dispatch both
    assert where(sim) == [((1, 1), E), ((1, 5), W)]
    assert [(d.handle, d.mask.tolist()) for d in sim.pending if d.handle == 0] == [(0, [True, False, True])]
    paper = MapfObservation(sim).build([0])[0]
    through = MapfObservation(sim, layout="look_through").build([0])[0]
    # The paper's layout: no alternative branch, so nothing about the main line beyond S, and no row 2.
    assert not paper[0, 23:37].any() and not paper[0, 45:53].any() and not paper[2].any()
    np.testing.assert_array_equal(through[0, :23], paper[0, :23])
    np.testing.assert_array_equal(through[0, 37:45], paper[0, 37:45])
    alt_block = {name for name, _ in MAPF_FEATURES[23:37]}
    assert {k: v for k, v in feats(through[0]).items() if k in alt_block} == expect({
        "alt_exists": 1, "alt_is_shortest": 1,  # marked as lying on the planned path
        "alt_seg_len": 3 / D_LOOP, "alt_dist_target": 4 / D_LOOP,  # (1, 3)..M, then one cell to (1, 6)
        "alt_n_opposing": 0.1, "alt_dist_opposing": 3 / D_LOOP, "alt_dist_same": 1, "alt_n_predicted_conflicts": 0.1,
    })
    np.testing.assert_array_equal(through[2], MapfObservation(sim).train_vectors([1])[0])  # row 2: train 1 met there
    with pytest.raises(KeyError, match="unknown MAPF layout"):
        MapfObservation(sim, layout="nope")
