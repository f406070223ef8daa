"""Our Yen's k shortest loop-free paths give exactly networkx's paths, in networkx's order, on whole maps."""

from __future__ import annotations

from itertools import islice

import networkx as nx
import numpy as np
import pytest

from sb3_flatland.levels import make_env
from sb3_flatland.sim.rail_graph import RailGraph
from sb3_flatland.sim.simple_paths import SimplePaths
from test_sim import RAILS, _any_env


def _networkx_paths(graph: RailGraph, start: int, key: tuple[int, ...], k: int) -> list[list[int]]:
    """The reference: networkx on the state graph with a sink joined from the target states."""
    g = nx.DiGraph()
    src, _ = np.nonzero(graph.successor >= 0)
    g.add_edges_from(zip(src.tolist(), graph.successor[graph.successor >= 0].tolist()))
    sink = ("sink", key)
    g.add_edges_from((t, sink) for t in key)
    return [p[:-1] for p in islice(nx.shortest_simple_paths(g, start, sink), k)]


@pytest.mark.parametrize("k", [2, 3])
@pytest.mark.parametrize("level, seed", [(0, 0), (1, 3), (2, 7), (4, 1)])
def test_same_paths_as_networkx_for_every_train_of_a_level(level, seed, k):
    env = make_env(level, seed)
    graph = RailGraph(env.rail)
    n_alternatives = 0
    for a in env.agents:
        start, key = graph.state_id(a.initial_configuration), graph.target_key(a.targets)
        got = graph.k_shortest_paths(start, key, k)
        assert got == _networkx_paths(graph, start, key, k)
        n_alternatives += len(got) > 1
    assert n_alternatives > 0  # the maps do have next-shortest paths


@pytest.mark.parametrize("k", [2, 4])
@pytest.mark.parametrize("rail", list(RAILS))
def test_same_paths_as_networkx_from_every_state_of_a_hand_made_rail(rail, k):
    graph = RailGraph(_any_env(rail).rail)
    states = np.flatnonzero((graph.successor >= 0).any(axis=1)).tolist()
    for target in states[:: max(1, len(states) // 6)]:
        key = (target,)
        for start in states:
            if graph.table(key).dist[start] < np.iinfo(np.int32).max:
                assert graph.k_shortest_paths(start, key, k) == _networkx_paths(graph, start, key, k), (start, target)


def test_unreachable_and_one_path_cases():
    # A line 0 -> 1 -> 2 with a dead branch 0 -> 3.
    paths = SimplePaths([[1, 3], [2], [], []])
    assert paths.shortest_simple_paths(0, [2], 3) == [[0, 1, 2]]
    assert paths.shortest_simple_paths(2, [0], 3) == []
    assert paths.shortest_simple_paths(1, [1], 2) == [[1]]


@pytest.mark.parametrize("level, seed", [(2, 7), (4, 1)])
def test_given_distances_change_nothing_but_the_cost(level, seed):
    """The distance table's distances bound the skipped spur searches as the search's own would: same paths."""
    env = make_env(level, seed)
    graph = RailGraph(env.rail)
    paths = SimplePaths([row[row >= 0].tolist() for row in graph.successor])
    for a in env.agents:
        start, key = graph.state_id(a.initial_configuration), graph.target_key(a.targets)
        dist = graph.table(key).dist.tolist()
        for k in (2, 3):
            assert paths.shortest_simple_paths(start, key, k, dist) == paths.shortest_simple_paths(start, key, k)
