"""The train-conflict graph on hand-made rails (exact values), and its padding, pruning and errors.

Distances are in cells; the edge features divide them by the horizon (10 here unless said).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from sb3_flatland.observations.conflict_graph import (
    EDGE_FEATURES, N_EDGE_FEATURES, N_NODE_FEATURES, NODE_FEATURES, ConflictGraph, ConflictGraphError, conflict_graph_space,
    feature_tables, slot_masks,
)
from sb3_flatland.observations.mapf import N_FEATURES
from sb3_flatland.sim.decisions import Decision, DecisionKind
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, W, Train, build_env  # noqa: E402

EDGE = {name: i for i, (name, _) in enumerate(EDGE_FEATURES)}
NODE = {name: i for i, (name, _) in enumerate(NODE_FEATURES)}


def graph_of(rail, trains, horizon=10, n_slots=4, k=2, t_max=30):
    sim = Simulator(build_env(rail, trains, t_max))
    return sim, ConflictGraph(sim, n_slots=n_slots, k=k, horizon=horizon)


def test_two_trains_facing_each_other_on_the_passing_loop_get_an_opposing_edge_with_their_distances():
    sim, g = graph_of(rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1))])
    e = g.edges(np.arange(2))
    assert e["src"].tolist() == [0, 1] and e["dst"].tolist() == [1, 0]
    assert e["opposing"].tolist() == [True, True] and e["same"].tolist() == [False, False]
    # Each starts at its end of the line: its first shared cell is its own start (0 cells), which the other
    # reaches after 5; all six main-line cells are shared, and the loop's two switches lie inside.
    assert e["dist_src"].tolist() == [0, 0] and e["dist_dst"].tolist() == [5, 5]
    assert e["shared"].tolist() == [6, 6] and e["passing"].tolist() == [True, True]
    obs = g.build(sim.pending)
    assert obs["nbr_mask"].tolist() == [[1, 0], [1, 0], [0, 0], [0, 0]]
    assert obs["nbr_index"][:2, 0].tolist() == [1, 0]
    expected = np.zeros(N_EDGE_FEATURES, dtype=np.float32)
    expected[[EDGE["opposing"], EDGE["passing_place"]]] = 1.0
    expected[EDGE["dist_other"]], expected[EDGE["shared_len"]] = 0.5, 0.6
    np.testing.assert_array_equal(obs["nbr_attr"][0, 0], expected)
    np.testing.assert_array_equal(obs["nbr_attr"][1, 0], expected)
    assert not obs["nbr_attr"][:, 1].any() and not obs["nbr_attr"][2:].any()


def test_trains_whose_paths_never_meet_get_no_edge():
    sim, g = graph_of(rails.passing_loop(), [Train((1, 1), E, (1, 3)), Train((1, 6), W, (1, 5))])
    assert g.edges(np.arange(2))["src"].size == 0
    obs = g.build(sim.pending)
    assert not obs["nbr_mask"].any() and obs["node_mask"].tolist() == [1, 1, 0, 0]


def test_a_follower_sees_who_is_ahead():
    sim, g = graph_of(rails.single_track(10), [Train((0, 1), E, (0, 8)), Train((0, 3), E, (0, 8))])
    e = g.edges(np.arange(2))
    assert e["same"].tolist() == [True, True] and e["opposing"].tolist() == [False, False]
    # Train 0 reaches the first shared cell (0, 3) after 2 cells, where train 1 starts; the other way round for 1.
    assert e["dist_src"].tolist() == [2, 0] and e["dist_dst"].tolist() == [0, 2]
    assert e["shared"].tolist() == [6, 6] and e["passing"].tolist() == [False, False]


def test_the_look_ahead_runs_to_the_end_of_the_section_past_the_horizon():
    # A 10-cell single track has no switch: with a 2-cell horizon both paths still run to the far end, so the
    # two trains facing each other meet; distances beyond the horizon clip to 1.
    sim, g = graph_of(rails.single_track(10), [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))], horizon=2)
    P = g.paths(np.arange(2))
    assert (P < sim.graph.n_states).sum(axis=1).tolist() == [8, 8]
    e = g.edges(np.arange(2))
    assert e["opposing"].all() and e["dist_dst"].tolist() == [7, 7]
    obs = g.build(sim.pending)
    assert obs["nbr_attr"][0, 0, EDGE["dist_other"]] == 1.0 and obs["nbr_attr"][0, 0, EDGE["shared_len"]] == 1.0


def test_nodes_hold_the_mapf_vector_and_the_pending_decision():
    sim, g = graph_of(rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1))])
    pending = sim.pending
    assert [d.kind for d in pending] == [DecisionKind.DISPATCH, DecisionKind.DISPATCH]
    obs = g.build(pending)
    np.testing.assert_array_equal(obs["nodes"][:2, :N_FEATURES], g.mapf.train_vectors(np.arange(2)))
    np.testing.assert_array_equal(obs["nodes"][:2, :3 * N_FEATURES], g.mapf.build(np.arange(2)).reshape(2, -1))
    assert obs["nodes"][:2, NODE["pending_dispatch"]].tolist() == [1, 1]
    assert obs["nodes"][:2, NODE["on_map"]].tolist() == [0, 0]
    assert not obs["nodes"][2:].any()
    # Without the decisions (a train with none), the node says so.
    obs = g.build([])
    assert obs["nodes"][:2, NODE["no_decision"]].tolist() == [1, 1]
    assert obs["nodes"][:2, NODE["pending_dispatch"]].tolist() == [0, 0]


def test_arrived_and_hopeless_trains_are_not_present():
    # T_max 6: the 8-cell run of train 0 cannot make it any more, train 1's 2 cells can.
    sim, g = graph_of(rails.single_track(10), [Train((0, 1), E, (0, 8)), Train((0, 7), E, (0, 8))], t_max=6)
    assert g.present().tolist() == [False, True]
    while not sim.done:
        sim.step({d.handle: 0 for d in sim.pending})
    assert not g.present().any() and not g.build([])["node_mask"].any()


def test_each_node_keeps_its_most_urgent_neighbours_opposing_first():
    # Train 0 heads east; 1 follows it closely (it shares every cell of 0's path), 2 and 3 come the other way.
    # With k=2 train 0 keeps the two opposing trains and drops the follower.
    trains = [Train((0, 2), E, (0, 9)), Train((0, 1), E, (0, 9)), Train((0, 7), W, (0, 0)), Train((0, 9), W, (0, 0))]
    sim, g = graph_of(rails.single_track(12), trains, n_slots=4, k=2, horizon=12)
    obs = g.build(sim.pending)
    assert obs["nbr_index"][0].tolist() == [2, 3]
    assert obs["nbr_attr"][0, :, EDGE["opposing"]].tolist() == [1, 1]


def test_slot_masks_allow_exactly_the_pending_decisions():
    decisions = [Decision(1, DecisionKind.DISPATCH, np.array([True, True])),
                 Decision(2, DecisionKind.ROUTING, np.array([True, False, True]))]
    assert slot_masks(decisions, 4).astype(int).tolist() == [[1, 0, 0], [1, 1, 0], [1, 0, 1], [1, 0, 0]]


def test_space_shapes_and_the_feature_tables():
    space = conflict_graph_space(5, 3)
    assert space["nodes"].shape == (5, N_NODE_FEATURES) and space["nbr_attr"].shape == (5, 3, N_EDGE_FEATURES)
    assert N_NODE_FEATURES == 3 * N_FEATURES + 6
    names = [n for n, _ in NODE_FEATURES]
    assert names[53] == "met_planned_present" and names[106] == "met_alt_present" and names[159] == "pending_dispatch"
    table = feature_tables()
    # The MAPF rows as blocks (their features are the MAPF table's), every other feature on its own row.
    assert "| 53-105 | `met_planned_present` ... `met_planned_alt_alt_travel_cost` |" in table
    assert all(f"| {i} | `{n}` |" in table for i, n in enumerate(names) if i >= 159)
    assert all(f"| {i} | `{n}` |" in table for i, (n, _) in enumerate(EDGE_FEATURES))


def test_a_graph_fits_its_space_on_a_level():
    sim = Simulator.from_level(2, 1)
    g = ConflictGraph(sim, n_slots=20)
    from sb3_flatland.registry import make_controller

    ctrl = make_controller("greedy")
    ctrl.reset(sim)
    edges = 0
    for _ in range(30):
        obs = g.build(sim.pending)
        assert g.space.contains(obs)
        # Every kept neighbour is a present train, never the node itself.
        s, j = np.nonzero(obs["nbr_mask"])
        assert obs["node_mask"][obs["nbr_index"][s, j]].all() and (obs["nbr_index"][s, j] != s).all()
        edges += int(obs["nbr_mask"].sum())
        sim.step(ctrl.act(sim, sim.pending))
    assert edges > 0


def test_bad_arguments_raise():
    sim = Simulator(build_env(rails.single_track(10), [Train((0, 1), E, (0, 8)), Train((0, 3), E, (0, 8))], 30))
    with pytest.raises(ConflictGraphError, match="2 trains"):
        ConflictGraph(sim, n_slots=1)
    with pytest.raises(ConflictGraphError, match=">= 1"):
        ConflictGraph(sim, n_slots=2, k=0)
    with pytest.raises(ConflictGraphError, match=">= 1"):
        ConflictGraph(sim, n_slots=2, horizon=0)


def test_the_feature_tables_are_documented_in_the_module_and_the_views_page():
    from pathlib import Path

    from sb3_flatland.observations import conflict_graph

    assert feature_tables() in conflict_graph.__doc__
    assert feature_tables() in (Path(__file__).resolve().parents[1] / "docs" / "views.md").read_text()
