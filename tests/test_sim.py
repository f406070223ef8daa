"""Tests of the shared simulator (sb3_flatland.sim) on hand-made rails and on seeded levels.

Exact expected values come from Flatland 4.3.0's movement rules:
a train with earliest departure ED is READY at step max(ED, 1); a READY train given MOVE_FORWARD stands on
its initial cell one step later; a speed-1 train then advances one cell per step and is removed from the
map at the step it enters its target cell. So a train dispatched at step t that needs d cells arrives at
step t + 1 + d.
"""

from __future__ import annotations

import math
import os
import sys
from typing import Callable

import numpy as np
import pytest
from flatland.core.env_observation_builder import DummyObservationBuilder
from flatland.env_generation.env_generator import env_generator
from flatland.envs.rail_env_action import RailEnvActions
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.errors import (
    EpisodeFinishedError,
    InvalidActionError,
    InvalidLevelError,
    InvalidSeedError,
    Sb3FlatlandError,
    UnknownNameError,
)
from sb3_flatland.levels import LEVELS, Level, get_level, make_env
from sb3_flatland.sim.deadlocks import find_deadlocked
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.metrics import compute_metrics
from sb3_flatland.sim.rail_graph import UNREACHABLE, RailGraph
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.sim.options import SimOptions

#: These tests describe the paper's decision set (branch choices only); holding decisions: tests/test_decision_sets.py.
PAPER = "decision_points"

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, N, S, W, Train, build_env  # noqa: E402

FORWARD, LEFT, RIGHT, STOP_MOVING = (
    RailEnvActions.MOVE_FORWARD.value,
    RailEnvActions.MOVE_LEFT.value,
    RailEnvActions.MOVE_RIGHT.value,
    RailEnvActions.STOP_MOVING.value,
)
HEAVY_MALFUNCTIONS = Level(n_trains=10, width=30, height=30, n_cities=2, malfunction_interval=20, name="heavy")


# ------------------------------------------------------------------------------------------ helpers
def where(sim: Simulator) -> list:
    """Each train's ((row, col), heading), or None when off the map."""
    return [sim.graph.state_of(s) if s >= 0 else None for s in sim.positions]


def pending_of(sim: Simulator) -> list[tuple[int, DecisionKind, list[bool]]]:
    return [(d.handle, d.kind, d.mask.tolist()) for d in sim.pending]


def answer_all(sim: Simulator, action: int = 0) -> dict[int, int]:
    return {d.handle: action for d in sim.pending}


def run_to_end(sim: Simulator, policy: Callable[[Simulator], dict] = answer_all, max_calls: int = 10_000) -> None:
    for _ in range(max_calls):
        if sim.done:
            return
        sim.step(policy(sim))
    raise AssertionError("episode did not end")


def record_env_calls(env) -> list[tuple[dict, dict]]:
    """Wrap env.step so every timestep's (Flatland action dict, per-train reward dict) is recorded."""
    log: list[tuple[dict, dict]] = []
    step = env.step

    def recording_step(action_dict):
        actions = {int(h): int(a) for h, a in action_dict.items()}
        obs, rewards, dones, info = step(action_dict)
        log.append((actions, dict(rewards)))
        return obs, rewards, dones, info

    env.step = recording_step
    return log


def rewards_of(log: list[tuple[dict, dict]]) -> list[dict]:
    return [r for _, r in log]


def sid(sim_or_graph, state) -> int:
    g = sim_or_graph.graph if isinstance(sim_or_graph, Simulator) else sim_or_graph
    return g.state_id(state)


def one_train_loop(**kw) -> Simulator:
    """One train on the passing loop from (1, 1) heading east to (1, 6) (5 cells on the main line)."""
    skip = kw.pop("skip_steps", True)
    env = build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6), **kw)], 30)
    return Simulator(env, skip_steps=skip, options=SimOptions(PAPER))


# Hand-made rails: (builder, expected decision states).
RAILS = {
    "passing_loop": (rails.passing_loop, {((1, 2), E), ((1, 5), W)}),
    "trap_spur": (rails.trap_spur, {((3, 2), E), ((1, 2), S)}),
    "fork": (rails.fork, {((1, 2), E)}),
    "single_track": (rails.single_track, set()),
    "ring": (rails.ring, set()),
}


def _any_env(name: str):
    """An env on a hand-made rail with one train (start/target chosen per rail), or a generated level."""
    if name == "level0":
        return make_env(0, 11)
    trains = {
        "passing_loop": [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1))],
        "trap_spur": [Train((3, 1), E, (3, 6)), Train((0, 3), E, (3, 6))],
        "fork": [Train((1, 1), E, (0, 4)), Train((2, 3), W, (1, 0))],
        "single_track": [Train((0, 1), E, (0, 8))],
        "ring": [Train((0, 1), E, (2, 1))],
    }[name]
    return build_env(RAILS[name][0](), trains, 40)


# ------------------------------------------------------------------------------- hand-made rails
@pytest.mark.parametrize("name", list(RAILS))
def test_handmade_rails_are_closed_networks_of_legal_cells(name):
    env = _any_env(name)
    rail = env.rail
    n_states = 0
    for r in range(rail.height):
        for c in range(rail.width):
            assert rail.transitions.is_valid(int(rail.grid[r, c]))
            for d in range(4):
                if not rail.is_valid_configuration(((r, c), d)):
                    continue
                n_states += 1
                for succ in rail.get_successor_configurations(((r, c), d)):
                    assert rail.is_valid_configuration(succ)
                # every exit leads into the map and to a state that can go on
                assert len(rail.get_successor_configurations(((r, c), d))) == sum(rail.get_transitions(((r, c), d)))
    # valid (cell, heading) states: 2 per plain track cell, 1 per dead end, 3 per simple or symmetric switch
    assert n_states == {"passing_loop": 24, "trap_spur": 26, "fork": 16, "single_track": 18, "ring": 16}[name]
    for a in env.agents:
        assert a.state_machine.state == TrainState.WAITING and a.current_configuration is None
    assert env._max_episode_steps == 40


def test_build_env_sets_timetable_and_targets():
    env = build_env(rails.single_track(), [Train((0, 1), E, (0, 8), earliest_departure=3, latest_arrival=17),
                                          Train((0, 8), W, (0, 2), earliest_departure=0, latest_arrival=9)], 23)
    a0, a1 = env.agents
    assert (a0.earliest_departure, a0.latest_arrival) == (3, 17)
    assert (a1.earliest_departure, a1.latest_arrival) == (0, 9)
    # Every valid heading at the target cell counts (a straight horizontal cell: east and west).
    assert a0.targets == {((0, 8), E), ((0, 8), W)}
    assert a1.targets == {((0, 2), E), ((0, 2), W)}
    assert env._max_episode_steps == 23
    dm = env.distance_map.get()
    assert dm[0, 0, 1, E] == 7 and dm[1, 0, 8, W] == 6


def test_handmade_train_enters_moves_and_arrives():
    env = build_env(rails.single_track(), [Train((0, 1), E, (0, 5))], 20)
    seen = []
    for _ in range(6):
        env.step({0: FORWARD})
        a = env.agents[0]
        seen.append((env._elapsed_steps, a.current_configuration, a.state_machine.state))
    assert seen[0] == (1, None, TrainState.READY_TO_DEPART)
    assert seen[1] == (2, ((0, 1), E), TrainState.MOVING)
    assert seen[2] == (3, ((0, 2), E), TrainState.MOVING)
    assert seen[4] == (5, ((0, 4), E), TrainState.MOVING)
    assert seen[5] == (6, None, TrainState.DONE)
    assert env.agents[0].arrival_time == 6
    assert env.dones["__all__"]


def test_scheduled_malfunction_helper_breaks_the_train():
    env = build_env(rails.single_track(), [Train((0, 1), E, (0, 8))], 20, malfunctions={(3, 0): 2})
    cells = []
    for _ in range(6):
        env.step({0: FORWARD})
        cfg = env.agents[0].current_configuration
        cells.append(cfg[0] if cfg else None)
    # On the map at step 2, broken during steps 3 and 4, moving again at step 5.
    assert cells == [None, (0, 1), (0, 1), (0, 1), (0, 2), (0, 3)]
    assert env.agents[0].malfunction_handler.num_malfunctions == 1


# ----------------------------------------------------------------------------------- rail graph
@pytest.mark.parametrize("name", list(RAILS))
def test_decision_states_are_exactly_the_facing_switches(name):
    expected = RAILS[name][1]
    env = _any_env(name)
    g = RailGraph(env.rail)
    got = {g.state_of(s) for s in np.flatnonzero(g.is_decision)}
    assert got == expected
    for s in np.flatnonzero(g.is_decision):
        assert g.n_exits[s] == 2


@pytest.mark.parametrize("name", list(RAILS) + ["level0"])
def test_exits_successors_and_actions_agree_with_flatland(name):
    env = _any_env(name)
    rail = env.rail
    g = RailGraph(rail)
    n_checked = 0
    for s in range(g.n_states):
        (r, c), d = g.state_of(s)
        trans = rail.get_transitions(((r, c), d))
        assert g.exits[s].tolist() == [bool(t) for t in trans]
        assert g.n_exits[s] == sum(trans)
        for e in range(4):
            if not g.exits[s, e]:
                assert g.exit_action[s, e] == -1 and g.successor[s, e] == -1
                continue
            act = int(g.exit_action[s, e])
            new_cfg, _ = rail.apply_action_independent(RailEnvActions(act), ((r, c), d))
            assert new_cfg == g.state_of(g.successor[s, e]), (g.state_of(s), e)
            assert new_cfg[1] == e
            n_checked += 1
    assert n_checked > 0


def test_exit_actions_on_the_passing_loop_and_fork():
    g = RailGraph(build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 10).rail)
    s_east = g.state_id(((1, 2), E))
    assert g.exit_action[s_east].tolist() == [LEFT, FORWARD, -1, -1]  # N via the siding, E on the main line
    m_west = g.state_id(((1, 5), W))
    assert g.exit_action[m_west].tolist() == [RIGHT, -1, -1, FORWARD]  # N via the siding, W on the main line
    assert g.exit_action[g.state_id(((0, 2), N))].tolist() == [-1, FORWARD, -1, -1]  # a curve: single exit
    assert g.exit_action[g.state_id(((1, 0), W))].tolist() == [-1, FORWARD, -1, -1]  # dead end: turn back
    assert g.state_of(g.successor[g.state_id(((1, 0), W)), E]) == ((1, 1), E)
    gf = RailGraph(build_env(rails.fork(), [Train((1, 1), E, (0, 4))], 10).rail)
    assert gf.exit_action[gf.state_id(((1, 2), E))].tolist() == [LEFT, -1, RIGHT, -1]


@pytest.mark.parametrize("name", list(RAILS) + ["level0"])
def test_distance_tables_equal_flatland_distance_map(name):
    env = _any_env(name)
    g = RailGraph(env.rail)
    dm = env.distance_map.get()
    for i, a in enumerate(env.agents):
        dist = g.table(a.targets).dist.astype(float).reshape(g.height, g.width, 4)
        dist[dist == UNREACHABLE] = np.inf
        np.testing.assert_array_equal(dist, dm[i])


def test_distance_table_routes_on_the_passing_loop():
    g = RailGraph(build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 10).rail)
    t = g.table({((1, 6), E), ((1, 6), W)})
    st = g.state_id
    assert t.dist[st(((1, 1), E))] == 5
    assert t.dist[st(((1, 2), E))] == 4
    assert t.dist[st(((0, 2), N))] == 5  # the siding: 2 cells longer than the main line
    assert g.state_of(t.planned_next[st(((1, 2), E))]) == ((1, 3), E)
    assert g.state_of(t.alt_next[st(((1, 2), E))]) == ((0, 2), N)
    assert t.alt_next[st(((1, 3), E))] == -1  # no switch, no alternative
    assert t.dist[st(((1, 6), E))] == 0 and t.planned_next[st(((1, 6), E))] == -1
    # Heading west from (1, 1) the train must reverse at the dead end (1, 0): 1 + 1 + 5 cells.
    assert t.dist[st(((1, 1), W))] == 7
    assert [g.state_of(s)[0] for s in g.follow(st(((1, 1), E)), t)] == [(1, 1), (1, 2), (1, 3), (1, 4), (1, 5), (1, 6)]
    assert g.table(t.targets) is t  # cached per target set


def test_trap_branch_cannot_reach_the_target():
    g = RailGraph(build_env(rails.trap_spur(), [Train((3, 1), E, (3, 6))], 10).rail)
    t = g.table({((3, 6), E), ((3, 6), W)})
    st = g.state_id
    assert t.dist[st(((2, 2), N))] == UNREACHABLE
    assert t.dist[st(((0, 2), N))] == UNREACHABLE  # clockwise on the ring
    assert t.dist[st(((1, 2), S))] == 3 + 2 + 5  # counter-clockwise: down, west to the dead end, back east
    assert t.alt_next[st(((3, 2), E))] == -1
    assert g.state_of(t.planned_next[st(((3, 2), E))]) == ((3, 3), E)


# ----------------------------------------------------------------------- decisions and actions
def test_dispatch_then_routing_with_alternative():
    sim = one_train_loop(latest_arrival=20)
    assert sim.elapsed_steps == 1  # READY at step max(ED, 1) = 1: first decision
    assert pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True])]
    assert sim.min_travel_time.tolist() == [6]
    sim.step({0: DispatchAction.DISPATCH})
    # Step 2 on (1, 1) (no decision, skipped), step 3 facing the switch.
    assert sim.elapsed_steps == 3
    assert where(sim) == [((1, 2), E)]
    assert pending_of(sim) == [(0, DecisionKind.ROUTING, [True, True, True])]
    assert sim.next_states(0) == (sid(sim, ((1, 3), E)), sid(sim, ((0, 2), N)))
    assert sim.distance_to_target(0) == 4
    assert sim.n_timesteps_skipped == 2  # step 1 (at construction) and step 3


def test_routing_mask_without_alternative():
    env = build_env(rails.trap_spur(), [Train((3, 1), E, (3, 6))], 30)
    sim = Simulator(env, options=SimOptions(PAPER))
    sim.step({0: DispatchAction.DISPATCH})
    assert (sim.elapsed_steps, where(sim)) == (3, [((3, 2), E)])
    assert pending_of(sim) == [(0, DecisionKind.ROUTING, [True, False, True])]
    assert sim.next_states(0) == (sid(sim, ((3, 3), E)), -1)
    with pytest.raises(InvalidActionError, match=r"train 0: routing action 1 is masked"):
        sim.step({0: RoutingAction.DEVIATE})
    with pytest.raises(InvalidActionError, match=r"train 0: routing action 1 is masked"):
        sim.step({0: 1})  # a plain int, as the fast path of the answers takes it, is named masked the same
    assert sim.elapsed_steps == 3 and pending_of(sim) == [(0, DecisionKind.ROUTING, [True, False, True])]
    sim.step({0: RoutingAction.PLANNED})
    assert sim.done and env.agents[0].arrival_time == 3 + 4
    assert sim.metrics().n_arrived == 1


@pytest.mark.parametrize(
    "action, cell_after, arrival",
    [
        (RoutingAction.PLANNED, ((1, 3), E), 7),  # main line
        (RoutingAction.DEVIATE, ((0, 2), N), 9),  # siding: 2 cells longer
        (RoutingAction.STOP, ((1, 2), E), 8),  # held one step, then planned
    ],
)
def test_routing_actions_move_the_train(action, cell_after, arrival):
    sim = one_train_loop(skip_steps=False)
    assert sim.elapsed_steps == 0 and sim.pending == []
    sim.step({})
    assert pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True])]
    sim.step({0: DispatchAction.DISPATCH})
    sim.step({})
    assert sim.elapsed_steps == 3 and where(sim) == [((1, 2), E)]
    sim.step({0: action})
    assert sim.elapsed_steps == 4
    assert where(sim) == [cell_after]
    if action == RoutingAction.STOP:
        assert sim.train_states.tolist() == [int(TrainState.STOPPED)]
        assert pending_of(sim) == [(0, DecisionKind.ROUTING, [True, True, True])]  # asked again
        sim.step({0: RoutingAction.PLANNED})
        assert where(sim) == [((1, 3), E)]
    else:
        assert sim.pending == []
    run_to_end(sim)
    assert sim.env.agents[0].arrival_time == arrival
    assert sim.elapsed_steps == arrival  # the episode ends when every train has arrived
    m = sim.metrics()
    assert (m.n_arrived, m.n_decisions) == (1, 3 if action == RoutingAction.STOP else 2)


def test_deviate_follows_the_siding_cell_by_cell():
    sim = one_train_loop(skip_steps=False)
    sim.step({})
    sim.step({0: DispatchAction.DISPATCH})
    sim.step({})
    sim.step({0: RoutingAction.DEVIATE})
    cells = [where(sim)[0][0]]
    while not sim.done:
        sim.step({})
        cells.append(where(sim)[0][0] if where(sim)[0] else None)
    assert cells == [(0, 2), (0, 3), (0, 4), (0, 5), (1, 5), None]


def test_dispatch_and_wait():
    sim = one_train_loop(skip_steps=False)
    sim.step({})
    assert sim.elapsed_steps == 1 and where(sim) == [None]
    sim.step({0: DispatchAction.WAIT})
    assert sim.elapsed_steps == 2 and where(sim) == [None]
    assert sim.train_states.tolist() == [int(TrainState.READY_TO_DEPART)]
    assert pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True])]
    sim.step({0: DispatchAction.DISPATCH})
    assert sim.elapsed_steps == 3 and where(sim) == [((1, 1), E)]
    assert sim.departure_step.tolist() == [3]
    assert sim.pending == []


@pytest.mark.parametrize("ed, first_ask", [(0, 1), (1, 1), (4, 4)])
def test_first_dispatch_decision_at_earliest_departure(ed, first_ask):
    sim = one_train_loop(earliest_departure=ed)
    assert sim.elapsed_steps == first_ask
    assert pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True])]


@pytest.mark.parametrize("t_max, asked", [(9, True), (8, False)])
def test_dispatch_only_when_the_train_can_still_arrive(t_max, asked):
    # 7 cells from (0, 1) to (0, 8): dispatched at step 1 it arrives at 1 + 1 + 7 = 9.
    sim = Simulator(build_env(rails.single_track(), [Train((0, 1), E, (0, 8), latest_arrival=t_max)], t_max), options=SimOptions(PAPER))
    assert sim.min_travel_time.tolist() == [8]
    if asked:
        assert pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True])]
        assert sim.dispatch_feasible(0)
        sim.step({0: DispatchAction.DISPATCH})
        assert sim.done and sim.env.agents[0].arrival_time == 9
        assert sim.metrics().n_arrived == 1
    else:
        assert sim.done and sim.elapsed_steps == 8  # never asked: the whole episode ran at construction
        m = sim.metrics()
        assert (m.n_cancelled, m.n_arrived, m.n_decisions) == (1, 0, 0)


def test_waiting_train_stops_being_asked_when_it_can_no_longer_arrive():
    sim = Simulator(build_env(rails.single_track(), [Train((0, 1), E, (0, 8))], 12), skip_steps=True, options=SimOptions(PAPER))
    asked = []
    while not sim.done:
        asked.append(sim.elapsed_steps)
        sim.step({0: DispatchAction.WAIT})
    assert asked == [1, 2, 3, 4]  # 4 + 8 = 12 = T_max is the last feasible dispatch
    assert sim.elapsed_steps == 12
    assert sim.metrics().n_cancelled == 1
    assert where(sim) == [None]


def test_decisions_translate_to_flatland_actions():
    env = build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1), earliest_departure=35)], 40)
    log = record_env_calls(env)
    sim = Simulator(env, skip_steps=False, options=SimOptions(PAPER))
    sim.step({})
    # Train 1 departs too late for its 5-cell trip (35 + 6 > 40): never asked, gets no action.
    assert sim.min_travel_time.tolist() == [6, 6]
    assert pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True])]
    sim.step({0: DispatchAction.WAIT})
    sim.step({0: DispatchAction.DISPATCH})
    assert sim.auto_actions() == {0: FORWARD}  # on the map: follow the plan
    sim.step({})
    assert sim.auto_actions() == {0: FORWARD}  # facing the switch, the planned exit is straight on
    sim.step({0: RoutingAction.STOP})
    sim.step({0: RoutingAction.DEVIATE})
    assert where(sim) == [((0, 2), N), None]
    assert sim.auto_actions() == {0: FORWARD}  # in the curve: its only exit
    sim.step({})
    assert [a for a, _ in log] == [{}, {}, {0: FORWARD}, {0: FORWARD}, {0: STOP_MOVING}, {0: LEFT}, {0: FORWARD}]
    run_to_end(sim)
    m = sim.metrics()
    assert (m.n_cancelled, m.n_arrived, m.n_decisions) == (1, 1, 4)
    # On the map at step 3, 1 cell to the switch, held there 1 step, then 6 cells via the siding.
    assert sim.departure_step.tolist() == [3, -1]
    assert env.agents[0].arrival_time == 3 + 1 + 1 + 6


@pytest.mark.parametrize(
    "actions, pattern",
    [
        ({}, r"missing \[0\]"),
        ({0: 0, 1: 0}, r"not pending \[1\]"),
        ({0: 2}, r"train 0: dispatch action 2 is outside 0\.\.1"),
        ({0: -1}, r"train 0: dispatch action -1 is outside"),
        ({0: 1.5}, r"train 0: dispatch action 1\.5 is outside"),
        ({0: "x"}, r"train 0: action 'x' is not an integer"),
        ({0: None}, r"train 0: action None is not an integer"),
        ({2: 0}, r"missing \[0\], not pending \[2\]"),  # one answer for one pending train, for a handle past the last
    ],
)
def test_invalid_dispatch_answers(actions, pattern):
    env = build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1), earliest_departure=5)], 30)
    sim = Simulator(env, options=SimOptions(PAPER))
    before = (sim.elapsed_steps, pending_of(sim), where(sim))
    with pytest.raises(InvalidActionError, match=pattern) as info:
        sim.step(actions)
    assert isinstance(info.value, ValueError) and isinstance(info.value, Sb3FlatlandError)
    assert (sim.elapsed_steps, pending_of(sim), where(sim)) == before  # nothing happened


@pytest.mark.parametrize("action, pattern", [(3, r"train 0: routing action 3 is outside 0\.\.2"),
                                             (-1, r"train 0: routing action -1"), (1.5, r"routing action 1\.5")])
def test_invalid_routing_answers(action, pattern):
    sim = one_train_loop()
    sim.step({0: 0})
    assert pending_of(sim) == [(0, DecisionKind.ROUTING, [True, True, True])]
    with pytest.raises(InvalidActionError, match=pattern):
        sim.step({0: action})
    assert sim.elapsed_steps == 3 and where(sim) == [((1, 2), E)]
    sim.step({0: np.int64(1)})  # numpy integers are fine: deviate through the siding
    assert sim.done and sim.env.agents[0].arrival_time == 9


def test_step_after_done_raises():
    sim = one_train_loop()
    run_to_end(sim)
    assert sim.done
    with pytest.raises(EpisodeFinishedError, match="ended at step 7"):
        sim.step({})
    with pytest.raises(EpisodeFinishedError):
        sim.step_raw({})
    assert issubclass(EpisodeFinishedError, RuntimeError)


def test_step_raw_validates_and_steps_one_timestep():
    sim = one_train_loop(skip_steps=False)
    with pytest.raises(InvalidActionError, match="train 0"):
        sim.step_raw({0: 7})
    with pytest.raises(InvalidActionError, match="train 3"):
        sim.step_raw({3: 2})
    sim.step_raw({0: FORWARD})
    sim.step_raw({0: RailEnvActions.MOVE_FORWARD})
    assert sim.elapsed_steps == 2 and where(sim) == [((1, 1), E)]


# ------------------------------------------------------------------------------------ deadlocks
def _per_step(sim: Simulator, steps: int) -> list[tuple]:
    """Advance a skip_steps=False simulator answering 0, recording (step, cells, deadlock_step)."""
    out = []
    for _ in range(steps):
        if sim.done:
            break
        sim.step(answer_all(sim))
        out.append((sim.elapsed_steps, [w[0] if w else None for w in where(sim)], sim.deadlock_step.tolist()))
    return out


def test_head_on_meeting_is_a_deadlock_at_the_meeting_step():
    env = build_env(rails.single_track(), [
        Train((0, 1), E, (0, 8)),
        Train((0, 8), W, (0, 1)),
        Train((0, 1), E, (0, 8), earliest_departure=2),  # follows train 0 one cell behind
    ], 30)
    sim = Simulator(env, skip_steps=False, options=SimOptions(PAPER))
    trace = _per_step(sim, 6)
    assert trace[3] == (4, [(0, 3), (0, 6), (0, 2)], [-1, -1, -1])
    # Step 5: trains 0 and 1 meet head-on; train 2 is queued behind train 0: all stuck for good.
    assert trace[4] == (5, [(0, 4), (0, 5), (0, 3)], [5, 5, 5])
    assert trace[5] == (6, [(0, 4), (0, 5), (0, 3)], [5, 5, 5])
    run_to_end(sim)
    assert sim.elapsed_steps == 30
    assert [w[0] for w in where(sim)] == [(0, 4), (0, 5), (0, 3)]
    assert sim.deadlock_step.tolist() == [5, 5, 5]
    m = sim.metrics()
    assert (m.n_deadlocked, m.n_arrived, m.n_in_transit, m.n_cancelled) == (3, 0, 0, 0)
    assert m.deadlock_rate == 1.0 and m.success_rate == 0.0
    assert math.isnan(m.arrival_delay)


def test_two_train_head_on_deadlock_with_skipping():
    env = build_env(rails.single_track(), [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))], 30)
    sim = Simulator(env, options=SimOptions(PAPER))
    sim.step({0: 0, 1: 0})
    assert sim.done  # no decision after the dispatch: the rest of the episode is skipped
    assert sim.deadlock_step.tolist() == [5, 5]
    assert sim.metrics().n_deadlocked == 2


def test_switch_facing_opposing_trains_on_both_branches_is_deadlocked():
    # Train 1 reaches the fork F=(1, 2) heading east while trains 0 and 2 stand on both branches facing F.
    env = build_env(rails.fork(), [
        Train((0, 3), W, (1, 0)),
        Train((1, 1), E, (0, 4)),
        Train((2, 3), W, (1, 0)),
    ], 30)
    sim = Simulator(env, skip_steps=False, options=SimOptions(PAPER))
    trace = _per_step(sim, 4)
    assert trace[2] == (3, [(0, 2), (1, 2), (2, 2)], [3, 3, 3])
    assert trace[3] == (4, [(0, 2), (1, 2), (2, 2)], [3, 3, 3])
    assert sim.pending == []  # a deadlocked train at a decision point is not asked
    run_to_end(sim)
    assert sim.metrics().n_deadlocked == 3


def test_switch_with_one_free_branch_is_not_deadlocked():
    env = build_env(rails.fork(), [Train((0, 3), W, (1, 0)), Train((1, 1), E, (2, 4))], 30)
    sim = Simulator(env, skip_steps=False, options=SimOptions(PAPER))
    trace = _per_step(sim, 3)
    assert trace[2] == (3, [(0, 2), (1, 2)], [-1, -1])
    # Train 1 at F may still take the free lower branch: it is asked, and the planned exit is south. The
    # upper branch also leads to its target (reversing at two dead ends), so deviating is allowed too.
    assert pending_of(sim) == [(1, DecisionKind.ROUTING, [True, True, True])]
    assert sim.auto_actions()[1] == RIGHT


RING_CW = [((0, 0), N), ((0, 1), E), ((0, 2), E), ((1, 2), S), ((2, 2), S), ((2, 1), W), ((2, 0), W), ((1, 0), N)]


def _full_ring(malfunctions=None):
    trains = [Train(c, h, RING_CW[(i + 3) % 8][0]) for i, (c, h) in enumerate(RING_CW)]
    return build_env(rails.ring(), trains, 30, malfunctions=malfunctions)


def test_full_ring_of_trains_rotates_and_is_not_a_deadlock():
    # Every train's only next cell holds the next train: a cycle of 8 "each waiting for the next one".
    # Flatland's motion check lets the whole chain advance together, so none of them is deadlocked.
    sim = Simulator(_full_ring(), skip_steps=False, options=SimOptions(PAPER))
    trace = _per_step(sim, 3)
    assert trace[1][1] == [c for c, _ in RING_CW]  # step 2: all 8 cells full
    assert trace[2][1] == [RING_CW[(i + 1) % 8][0] for i in range(8)]  # step 3: all moved one cell
    assert all(d == [-1] * 8 for _, _, d in trace)
    run_to_end(sim)
    assert sim.elapsed_steps == 5  # 3 cells each after entering at step 2
    m = sim.metrics()
    assert (m.n_arrived, m.n_deadlocked) == (8, 0)


def test_full_ring_stalled_by_a_breakdown_is_not_a_deadlock():
    # Train 0 breaks down at step 3 for 2 steps: the whole ring stands still (every train keeps its cell
    # and every next cell is occupied), then rotates on. Nobody may be reported deadlocked.
    sim = Simulator(_full_ring(malfunctions={(3, 0): 2}), skip_steps=False, options=SimOptions(PAPER))
    trace = _per_step(sim, 10)
    assert trace[1][1] == trace[2][1] == trace[3][1] == [c for c, _ in RING_CW]  # steps 2-4 stalled
    assert trace[4][1] == [RING_CW[(i + 1) % 8][0] for i in range(8)]  # step 5 moving again
    assert all(d == [-1] * 8 for _, _, d in trace)
    assert sim.done and sim.elapsed_steps == 7
    m = sim.metrics()
    assert (m.n_arrived, m.n_deadlocked, m.n_malfunctions) == (8, 0, 1)


def test_train_waiting_behind_a_broken_train_is_not_deadlocked():
    env = build_env(rails.single_track(), [Train((0, 2), E, (0, 8)), Train((0, 1), E, (0, 8))], 30,
                    malfunctions={(3, 0): 3})
    sim = Simulator(env, skip_steps=False, options=SimOptions(PAPER))
    trace = _per_step(sim, 8)
    assert [t[1] for t in trace[:7]] == [
        [None, None],
        [(0, 2), (0, 1)],
        [(0, 2), (0, 1)],  # train 0 broken (steps 3-5); train 1 waits right behind it
        [(0, 2), (0, 1)],
        [(0, 2), (0, 1)],
        [(0, 3), (0, 2)],
        [(0, 4), (0, 3)],
    ]
    assert all(d == [-1, -1] for _, _, d in trace)
    run_to_end(sim)
    assert [a.arrival_time for a in env.agents] == [11, 12]
    m = sim.metrics()
    assert (m.n_arrived, m.n_deadlocked, m.n_malfunctions) == (2, 0, 1)


def test_train_following_a_moving_train_is_not_deadlocked():
    env = build_env(rails.single_track(), [Train((0, 2), E, (0, 8)), Train((0, 1), E, (0, 8))], 30)
    sim = Simulator(env, skip_steps=False, options=SimOptions(PAPER))
    trace = _per_step(sim, 4)
    assert trace[3] == (4, [(0, 4), (0, 3)], [-1, -1])
    run_to_end(sim)
    assert [a.arrival_time for a in env.agents] == [8, 9]


def _occ(n_cells: int, cells: dict[int, int]) -> np.ndarray:
    occ = np.full(n_cells, -1, dtype=np.int64)
    for h, c in cells.items():
        occ[c] = h
    return occ


@pytest.mark.parametrize(
    "positions, wants, expected",
    [
        # head-on pair 0<->1, train 2 queued behind 0, train 3 elsewhere with a free cell ahead
        ({0: 1, 1: 2, 2: 0, 3: 5}, {0: [2], 1: [1], 2: [1], 3: [6]}, [0, 1, 2]),
        # a chain behind a train whose next cell is free: nobody
        ({0: 1, 1: 2, 2: 3}, {0: [2], 1: [3], 2: [4]}, []),
        # a cycle of three (0 -> 1's cell -> 2's cell -> 0's cell) can rotate: nobody
        ({0: 1, 1: 2, 2: 3}, {0: [2], 1: [3], 2: [1]}, []),
        # ... nor a train queued behind the cycle
        ({0: 1, 1: 2, 2: 3, 3: 0}, {0: [2], 1: [3], 2: [1], 3: [1]}, []),
        # a switch (train 1) facing opposing trains 0 and 2 on both branches: all three
        ({0: 0, 1: 1, 2: 2}, {0: [1], 1: [0, 2], 2: [1]}, [0, 1, 2]),
        # ... one branch free: nobody
        ({0: 0, 1: 1}, {0: [1], 1: [0, 2]}, []),
        # a chain of head-on pairs 0<->1<->2<->3 (a tree of pairs): all
        ({0: 0, 1: 1, 2: 2, 3: 3}, {0: [1], 1: [0, 2], 2: [1, 3], 3: [2]}, [0, 1, 2, 3]),
        # pairs closing a cycle 0<->1<->2<->0: the three can rotate either way: nobody
        ({0: 0, 1: 1, 2: 2}, {0: [1, 2], 1: [0, 2], 2: [0, 1]}, []),
        # two independent head-on pairs and a train with no exit at all (never "blocked")
        ({0: 0, 1: 1, 2: 3, 3: 4, 4: 6}, {0: [1], 1: [0], 2: [4], 3: [3], 4: []}, [0, 1, 2, 3]),
    ],
)
def test_find_deadlocked(positions, wants, expected):
    handles = sorted(positions)
    occ = _occ(10, positions)
    got = find_deadlocked(occ, [wants[h] for h in handles], handles)
    assert got == expected


def test_find_deadlocked_keeps_the_order_of_handles_and_ignores_others():
    occ = _occ(10, {7: 1, 4: 2, 9: 8})
    assert find_deadlocked(occ, [[2], [1]], [7, 4]) == [7, 4]
    assert find_deadlocked(occ, [[1], [2]], [4, 7]) == [4, 7]
    # Train 9's next cell holds train 4, which is not among the examined handles: not deadlocked.
    assert find_deadlocked(occ, [[2]], [9]) == []
    assert find_deadlocked(occ, [], []) == []


def test_find_deadlocked_with_known_deadlocked_trains():
    # Trains 0<->1 are a known head-on pair; 2 queues behind 0 and 3 behind 2: both join them.
    occ = _occ(10, {0: 1, 1: 2, 2: 0, 3: 9})
    assert find_deadlocked(occ, [[1], [0]], [2, 3], known={0, 1}) == [2, 3]
    # Without the pair among the examined or the known trains, nobody waits on a deadlocked set.
    assert find_deadlocked(occ, [[1], [0]], [2, 3]) == []
    # A cycle of three among the new trains still rotates, even beside a known pair.
    occ = _occ(10, {0: 1, 1: 2, 5: 5, 6: 6, 7: 7})
    assert find_deadlocked(occ, [[6], [7], [5]], [5, 6, 7], known={0, 1}) == []


def _deadlocked_from_scratch(sim: Simulator) -> set[int]:
    onmap = np.flatnonzero(sim.positions >= 0)
    occ = np.full(sim.graph.height * sim.graph.width, -1, dtype=np.int64)
    occ[sim.positions[onmap] // 4] = onmap
    handles = onmap.tolist()
    succ = sim.graph.successor
    return set(find_deadlocked(occ, [(succ[s][succ[s] >= 0] // 4).tolist() for s in sim.positions[handles]], handles))


@pytest.mark.parametrize("level, seed", [(2, 3), (LEVELS[1].with_speed_profile("fractional"), 4)])
def test_incremental_deadlocks_and_cell_exits_match_the_full_checks_every_timestep(level, seed):
    """The simulator examines only trains not yet deadlocked, and tests cell exits in integers; at every
    timestep of a greedy episode (which deadlocks) both equal the from-scratch rule and Flatland's own test."""
    from sb3_flatland.registry import make_controller

    sim = Simulator.from_level(level, seed, skip_steps=False)
    controller = make_controller("greedy")
    controller.reset(sim)
    n_dead = n_slow = 0
    while not sim.done:
        sim.step(controller.act(sim, sim.pending))
        assert set(np.flatnonzero(sim.deadlock_step >= 0).tolist()) == _deadlocked_from_scratch(sim)
        for h, a in enumerate(sim.env.agents):
            sc = a.speed_counter
            assert bool(sim._cell_exit[h]) == bool(sc.is_cell_exit(sc.max_speed)), (sim.elapsed_steps, h)
            n_slow += sc.max_speed < 1
        n_dead = max(n_dead, int((sim.deadlock_step >= 0).sum()))
    assert n_dead >= 2  # the episode exercised the incremental path
    assert (n_slow > 0) == (not isinstance(level, int))


def test_answers_in_any_order_and_of_any_integer_type_step_alike():
    """Plain ints in any order take _translate's one-pass check, numpy and enum values the checked loop: the same
    episode either way, with random valid answers of both layers."""
    def play(style: str) -> list:
        sim = Simulator.from_level(2, 3)
        rng = np.random.default_rng(0)
        trace = []
        while not sim.done:
            answers = [(d.handle, int(rng.choice(np.flatnonzero(d.mask)))) for d in sim.pending]
            if style == "reversed":
                answers = answers[::-1]
            elif style == "numpy":
                answers = [(np.int64(h), np.int64(a)) for h, a in answers]
            elif style == "enum":
                answers = [(h, (DispatchAction if d.kind == DecisionKind.DISPATCH else RoutingAction)(a))
                           for (h, a), d in zip(answers, sim.pending)]
            sim.step(dict(answers))
            trace.append((sim.elapsed_steps, sim.positions.tolist(), sim.deadlock_step.tolist()))
        return trace, sim.metrics().as_dict()

    first, metrics = play("pending order")
    assert len(first) > 20
    for style in ("reversed", "numpy", "enum"):
        trace, m = play(style)
        assert trace == first and _same(m, metrics), style


def test_deadlocks_found_after_a_restore_are_those_of_the_first_run():
    """The deadlock check remembers its last answer; a restore to before a deadlock and a replay find it again, at
    the same timestep, as does another branch."""
    from sb3_flatland.registry import make_controller

    sim = Simulator.from_level(2, 3, skip_steps=False)
    controller = make_controller("greedy")
    controller.reset(sim)
    snap = sim.snapshot()
    actions, first = [], []
    while not sim.done:
        actions.append(controller.act(sim, sim.pending))
        sim.step(actions[-1])
        first.append(sim.deadlock_step.tolist())
    assert max(first[-1]) > 0  # the greedy episode deadlocks
    for _ in range(2):
        sim.restore(snap)
        replay = []
        for a in actions:
            sim.step(a)
            replay.append(sim.deadlock_step.tolist())
        assert replay == first
        assert set(np.flatnonzero(sim.deadlock_step >= 0).tolist()) == _deadlocked_from_scratch(sim)


# -------------------------------------------------------------------------------------- metrics
def test_metrics_of_a_constructed_episode():
    env = build_env(rails.single_track(), [
        Train((0, 2), E, (0, 8), latest_arrival=20),  # on time: arrives at step 8
        Train((0, 1), E, (0, 8), latest_arrival=5),  # right behind: arrives at step 9, 4 steps late
        Train((0, 1), E, (0, 8), earliest_departure=25),  # 25 + 8 > 30: never asked, cancelled
    ], 30)
    calls = record_env_calls(env)
    sim = Simulator(env, options=SimOptions(PAPER))
    assert pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True]), (1, DecisionKind.DISPATCH, [True, True])]
    total = sim.step({0: 0, 1: 0})
    log = rewards_of(calls)
    assert sim.done and sim.elapsed_steps == 30
    assert [a.arrival_time for a in env.agents] == [8, 9, None]
    m = sim.metrics()
    assert (m.n_trains, m.max_episode_steps, m.elapsed_steps) == (3, 30, 30)
    assert (m.n_arrived, m.n_deadlocked, m.n_cancelled, m.n_in_transit) == (2, 0, 1, 0)
    assert (m.success_rate, m.deadlock_rate, m.cancelled_rate) == (2 / 3, 0.0, 1 / 3)
    assert m.arrival_delay == 2.0  # mean of max(0, 8 - 20) = 0 and max(0, 9 - 5) = 4
    assert (m.n_decisions, m.n_malfunctions) == (2, 0)
    # Flatland's rewards: -4 for the late arrival at step 9, -8 (shortest-path travel time) for the
    # cancelled train at the end of the episode; nothing else.
    assert len(log) == 30
    nonzero = {(t + 1, h): r for t, rew in enumerate(log) for h, r in rew.items() if r != 0}
    assert nonzero == {(9, 1): -4, (30, 2): -8}
    assert total == m.total_reward == sim.total_reward == -12.0
    assert m.normalized_reward == pytest.approx(1 - 12 / 90, abs=1e-12)
    _assert_normalized_reward_is_flatlands(env, log, m)


def _assert_normalized_reward_is_flatlands(env, log, m):
    n, t_max = env.get_num_agents(), env._max_episode_steps
    assert m.normalized_reward == pytest.approx(1.0 + m.total_reward / (t_max * n), abs=1e-12)
    # Flatland's evaluation service: per step, sum of rewards / (T_max * n); plus 1 at the end.
    service = sum(sum(r.values()) / (t_max * n) for r in log) + 1.0
    assert m.normalized_reward == pytest.approx(service, abs=1e-12)
    assert m.total_reward == pytest.approx(sum(sum(r.values()) for r in log), abs=1e-9)
    # DefaultRewards.normalize over the per-train episode sums (equal while no train is below -T_max).
    per_train = [sum(r[h] for r in log) for h in range(n)]
    if min(per_train) >= -t_max:
        assert m.normalized_reward == pytest.approx(
            env.rewards.normalize(*per_train, num_agents=n, max_episode_steps=t_max), abs=1e-12)


def test_metrics_when_nobody_arrives_is_nan_delay():
    env = build_env(rails.single_track(), [Train((0, 1), E, (0, 8), latest_arrival=12),
                                          Train((0, 8), W, (0, 1), latest_arrival=12)], 20)
    calls = record_env_calls(env)
    sim = Simulator(env, options=SimOptions(PAPER))
    run_to_end(sim)
    log = rewards_of(calls)
    m = sim.metrics()
    assert (m.n_arrived, m.n_deadlocked, m.n_cancelled, m.n_in_transit) == (0, 2, 0, 0)
    assert math.isnan(m.arrival_delay)
    # Both on the map at the end, 4 cells (a 5-cell path) from target: 12 - 20 - 5 = -13 each ("not reached").
    assert m.total_reward == -26.0
    assert m.normalized_reward == pytest.approx(1 - 26 / 40)
    _assert_normalized_reward_is_flatlands(env, log, m)


@pytest.mark.parametrize("level, seed", [(0, 2), (HEAVY_MALFUNCTIONS, 4)])
def test_normalized_reward_matches_flatland_on_levels(level, seed):
    env = make_env(level, seed)
    calls = record_env_calls(env)
    sim = Simulator(env, options=SimOptions(PAPER))
    rng = np.random.default_rng(seed)
    run_to_end(sim, lambda s: {d.handle: int(rng.choice(d.allowed())) for d in s.pending})
    log = rewards_of(calls)
    m = sim.metrics()
    assert len(log) == m.elapsed_steps == sim.elapsed_steps
    assert m.total_reward < 0  # a random policy loses something
    _assert_normalized_reward_is_flatlands(env, log, m)
    arrival = [a.arrival_time for a in env.agents]
    delays = [max(0, t - a.latest_arrival) for t, a in zip(arrival, env.agents) if t is not None]
    assert m.n_arrived == len(delays)
    if delays:
        assert m.arrival_delay == pytest.approx(np.mean(delays))
    assert m.n_cancelled == sum(a.state_machine.state.is_off_map_state() for a in env.agents)
    assert m.n_arrived + m.n_deadlocked + m.n_cancelled + m.n_in_transit == m.n_trains


def test_compute_metrics_from_arrays():
    m = compute_metrics(
        arrival_time=np.array([-1, 10, 15, -1, -1, 7]),
        latest_arrival=np.array([5, 12, 10, 3, 9, 2]),
        deadlocked=np.array([True, True, False, False, False, False]),  # train 1 arrived: not counted
        departed=np.array([True, True, True, False, True, True]),
        max_episode_steps=40,
        elapsed_steps=33,
        total_reward=-60.0,
        n_decisions=17,
        n_malfunctions=3,
    )
    assert (m.n_trains, m.max_episode_steps, m.elapsed_steps) == (6, 40, 33)
    assert (m.n_arrived, m.n_deadlocked, m.n_cancelled, m.n_in_transit) == (3, 1, 1, 1)
    assert m.arrival_delay == pytest.approx((0 + 5 + 5) / 3)
    assert m.normalized_reward == pytest.approx(1 - 60 / 240)
    assert (m.success_rate, m.deadlock_rate, m.cancelled_rate) == (0.5, 1 / 6, 1 / 6)
    assert (m.n_decisions, m.n_malfunctions, m.total_reward) == (17, 3, -60.0)
    d = m.as_dict()
    assert d["success_rate"] == 0.5 and d["n_in_transit"] == 1
    assert list(d) == type(m).field_names()


def test_compute_metrics_nobody_arrived():
    m = compute_metrics(
        arrival_time=np.array([-1, -1]), latest_arrival=np.array([5, 5]), deadlocked=np.array([False, False]),
        departed=np.array([False, False]), max_episode_steps=10, elapsed_steps=10, total_reward=-7.0,
        n_decisions=0, n_malfunctions=0,
    )
    assert math.isnan(m.arrival_delay)
    assert (m.n_arrived, m.n_cancelled, m.cancelled_rate) == (0, 2, 1.0)
    assert m.normalized_reward == pytest.approx(1 - 7 / 20)


# ------------------------------------------------------------------------------ snapshot/restore
def _observe(sim: Simulator, reward: float) -> tuple:
    env = sim.env
    return (
        sim.elapsed_steps,
        reward,
        sim.total_reward,
        tuple(sim.positions.tolist()),
        tuple(sim.train_states.tolist()),
        tuple(sim.deadlock_step.tolist()),
        tuple(sim.departure_step.tolist()),
        tuple((d.handle, int(d.kind), tuple(d.mask.tolist())) for d in sim.pending),
        tuple((a.malfunction_handler.malfunction_down_counter, a.malfunction_handler.num_malfunctions,
               a.speed_counter.speed, a.speed_counter.distance, a.arrival_time, a.current_configuration,
               a.old_configuration, a.state_machine.previous_state) for a in env.agents),
        tuple(sorted(env.rewards_dict.items())),
        tuple(sorted(env.dones.items(), key=str)),
        env.agent_positions.tobytes(),
        env.np_random.get_state()[1].tobytes(),
        env.np_random.get_state()[2],
        sim.done,
        sim.n_decisions,
        sim.n_timesteps_skipped,
    )


def _random_branch(sim: Simulator, seed: int, n_calls: int, actions=None) -> tuple[list, list]:
    rng = np.random.default_rng(seed)
    trace, used = [], []
    for k in range(n_calls):
        if sim.done:
            break
        acts = actions[k] if actions is not None else {d.handle: int(rng.choice(d.allowed())) for d in sim.pending}
        r = sim.step(acts)
        used.append(acts)
        trace.append(_observe(sim, r))
    return trace, used


def _reachable_ids(root, limit: int = 200_000) -> set[int]:
    """ids of the Python objects reachable from root through containers and dataclass fields."""
    seen: set[int] = set()
    stack = [root]
    while stack and len(seen) < limit:
        o = stack.pop()
        if id(o) in seen:
            continue
        seen.add(id(o))
        if isinstance(o, dict):
            stack.extend(o.keys())
            stack.extend(o.values())
        elif isinstance(o, (list, tuple, set, frozenset)):
            stack.extend(o)
        elif hasattr(o, "__dataclass_fields__"):
            stack.extend(getattr(o, f) for f in o.__dataclass_fields__)
        elif hasattr(o, "__dict__") and not isinstance(o, type):
            stack.extend(vars(o).values())
    return seen


@pytest.mark.parametrize("level, seed, skip", [(0, 3, True), (0, 5, False), (2, 4, True), (HEAVY_MALFUNCTIONS, 1, True),
                                               (HEAVY_MALFUNCTIONS, 6, False)])
def test_snapshot_restore_is_bit_identical(level, seed, skip):
    sim = Simulator(make_env(level, seed), skip_steps=skip)
    graph, rail, grid = sim.graph, sim.env.rail, sim.env.rail.grid
    _random_branch(sim, 100 + seed, 5 if skip else 15)  # somewhere mid-episode
    assert not sim.done
    snap = sim.snapshot()
    here = _observe(sim, 0.0)
    n_calls = 40 if skip else 60

    first, acts_a = _random_branch(sim, seed, n_calls)
    sim.restore(snap)
    assert _observe(sim, 0.0) == here
    replay, _ = _random_branch(sim, seed, n_calls, actions=acts_a)
    assert replay == first

    sim.restore(snap)
    other, acts_b = _random_branch(sim, seed + 1000, n_calls)
    assert acts_b != acts_a and other != first  # a genuinely different branch
    sim.restore(snap)
    again, _ = _random_branch(sim, seed, n_calls, actions=acts_a)
    assert again == first

    if level is HEAVY_MALFUNCTIONS:
        # Breakdowns started during the branch, so the malfunction random stream was restored too.
        assert sum(a[1] for a in first[-1][8]) > sum(a[1] for a in here[8])

    # The static rail and the graph are shared, not copied.
    assert sim.graph is graph and sim.env.rail is rail and sim.env.rail.grid is grid
    ids = _reachable_ids(snap)
    for static in (graph, rail, grid, graph.successor, graph.exits, sim.dist, sim.env.distance_map):
        assert id(static) not in ids


def test_snapshot_restore_to_the_end_gives_the_same_metrics():
    sim = Simulator(make_env(HEAVY_MALFUNCTIONS, 2))
    _random_branch(sim, 1, 3)
    snap = sim.snapshot()
    run_to_end(sim)
    m1 = sim.metrics().as_dict()
    sim.restore(snap)
    assert not sim.done
    run_to_end(sim, lambda s: {d.handle: 1 if d.mask[1] and d.kind == DecisionKind.ROUTING else 0 for d in s.pending})
    sim.restore(snap)
    run_to_end(sim)
    m2 = sim.metrics().as_dict()
    assert _same(m1, m2)


def test_snapshot_is_not_changed_by_later_steps():
    sim = one_train_loop()
    snap = sim.snapshot()
    positions = snap.tracking[0].copy()
    run_to_end(sim)
    np.testing.assert_array_equal(snap.tracking[0], positions)  # later steps do not touch the snapshot
    sim.restore(snap)
    assert sim.elapsed_steps == 1 and pending_of(sim) == [(0, DecisionKind.DISPATCH, [True, True])]
    sim.step({0: 0})
    sim.step({0: RoutingAction.DEVIATE})
    assert sim.done and sim.env.agents[0].arrival_time == 9


# --------------------------------------------------------------------------------- determinism
def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _static(env) -> tuple:
    return (
        env.rail.grid.tobytes(),
        env.rail.grid.shape,
        env._max_episode_steps,
        tuple((a.initial_configuration, tuple(sorted(a.targets)), a.earliest_departure, a.latest_arrival,
               a.speed_counter.max_speed) for a in env.agents),
    )


def _greedy(env) -> tuple[list, dict]:
    sim = Simulator(env, options=SimOptions(PAPER))
    trace = []
    while not sim.done:
        r = sim.step(answer_all(sim))
        trace.append(_observe(sim, r))
    return trace, sim.metrics().as_dict()


@pytest.mark.parametrize("level, seed", [(0, 0), (1, 9), (HEAVY_MALFUNCTIONS, 3)])
def test_make_env_is_deterministic(level, seed):
    e1, e2 = make_env(level, seed), make_env(level, seed)
    assert _static(e1) == _static(e2)
    lvl = get_level(level)
    assert e1.get_num_agents() == lvl.n_trains and e1.rail.grid.shape == (lvl.height, lvl.width)
    t1, m1 = _greedy(e1)
    t2, m2 = _greedy(e2)
    assert t1 == t2
    assert _same(m1, m2)
    e3 = make_env(level, seed + 1)
    assert _static(e3) != _static(e1)
    assert not np.array_equal(e3.rail.grid, e1.rail.grid)


@pytest.mark.parametrize("seed", [0, 7])
def test_make_env_matches_flatland_env_generator(seed):
    ours = make_env(0, seed)
    theirs, _, _ = env_generator(n_agents=7, x_dim=30, y_dim=30, n_cities=2, max_rail_pairs_in_city=2,
                                 malfunction_interval=540, speed_ratios={1.0: 1.0}, seed=seed)
    assert _static(ours) == _static(theirs)
    assert [a.waypoints for a in ours.agents] == [a.waypoints for a in theirs.agents]
    # Same malfunction stream: step both with every train always moving forward.
    theirs.obs_builder = DummyObservationBuilder()
    while not ours.dones["__all__"]:
        actions = {i: FORWARD for i in range(ours.get_num_agents())}
        _, r1, _, _ = ours.step(actions)
        _, r2, _, _ = theirs.step(actions)
        assert r1 == r2
        assert [(a.current_configuration, a.state_machine.state, a.malfunction_handler.malfunction_down_counter)
                for a in ours.agents] == [
            (a.current_configuration, a.state_machine.state, a.malfunction_handler.malfunction_down_counter)
            for a in theirs.agents]
    assert theirs.dones["__all__"]


# ---------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("name", ["level9", 7, -1, "foo", True, 2.0, None])
def test_unknown_level(name):
    with pytest.raises(UnknownNameError, match="unknown level"):
        make_env(name, 0)
    with pytest.raises(KeyError):
        get_level(name)


@pytest.mark.parametrize("name, expected", [(3, LEVELS[3]), ("3", LEVELS[3]), ("level4", LEVELS[4]), ("Level_0", LEVELS[0])])
def test_level_names(name, expected):
    assert get_level(name) is expected
    assert get_level(expected) is expected


@pytest.mark.parametrize("seed", [-1, 1.5, True, False, "3", None, 2**32])
def test_invalid_seed(seed):
    with pytest.raises(InvalidSeedError, match="seed"):
        make_env(0, seed)
    with pytest.raises(InvalidSeedError):
        Simulator.from_level(0, seed)


def test_impossible_level():
    with pytest.raises(InvalidLevelError, match="Flatland cannot build"):
        make_env(Level(n_trains=5, width=10, height=10, n_cities=6, malfunction_interval=0), 0)


@pytest.mark.parametrize("kwargs, exc", [
    (dict(n_trains=0), InvalidLevelError),
    (dict(width=9), InvalidLevelError),
    (dict(n_cities=True), InvalidLevelError),
    (dict(malfunction_interval=-5), InvalidLevelError),
    (dict(malfunction_duration=(5, 2)), InvalidLevelError),
    (dict(speed_profile={1.0: 0.5}), InvalidLevelError),
    (dict(speed_profile="warp"), UnknownNameError),
])
def test_invalid_level_parameters(kwargs, exc):
    base = dict(n_trains=3, width=20, height=20, n_cities=2, malfunction_interval=0)
    base.update(kwargs)
    with pytest.raises(exc):
        Level(**base)
