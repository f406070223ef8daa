"""Decision sets (sb3_flatland.sim.decision_sets): holding decisions before junctions, and the pp_decisions expert.

Times follow Flatland 4.3 at speed 1 (see tests/test_sim.py): a train with earliest departure ED is ready at
``max(ED, 1)`` and on its start cell one step after its dispatch; it moves one cell per step.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from sb3_flatland.controllers import PPDecisionController
from sb3_flatland.registry import make_controller
from sb3_flatland.errors import InvalidActionError, UnknownNameError
from sb3_flatland.evaluation import controller_name, run_episode, split_controller_name
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.decision_sets import DECISION_SETS, decision_states, holding_states
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import (DEAD_END_EAST, DEAD_END_SOUTH, DEAD_END_WEST, EMPTY, HORIZONTAL, VERTICAL, E, N, S, Train,  # noqa: E402
                   W, build_env, cell)


def states(sim_or_graph, mask: np.ndarray) -> set:
    g = sim_or_graph.graph if isinstance(sim_or_graph, Simulator) else sim_or_graph
    return {g.state_of(s) for s in np.flatnonzero(mask)}


# ----------------------------------------------------------------------------------------------- the sets
def test_holding_decisions_stand_before_junctions_and_nowhere_else():
    # Passing loop: junctions S = (1, 2) and M = (1, 5); see tests/rails.py.
    sim = Simulator(build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 30))
    g = sim.graph
    assert {divmod(int(c), g.width) for c in np.flatnonzero(g.is_junction_cell)} == {(1, 2), (1, 5)}
    branch = {((1, 2), E), ((1, 5), W)}
    last_cell = {((1, 1), E), ((0, 2), W), ((1, 3), W), ((1, 4), E), ((0, 5), E), ((1, 6), W)}
    second_cell = {((1, 0), W), ((0, 3), W), ((1, 4), W), ((1, 3), E), ((0, 4), E), ((1, 7), E)}
    assert states(g, decision_states(g, "decision_points")) == branch
    assert states(g, decision_states(g, "single_signals")) == branch | last_cell
    assert states(g, decision_states(g, "signals")) == branch | last_cell | second_cell
    assert states(g, holding_states(g, 1)) == last_cell
    assert states(sim, sim.is_decision_state) == branch | last_cell | second_cell  # the default set
    assert decision_states(g, "every_cell").sum() == g.valid.sum()
    # Not asked: the switches in trailing direction, the cells after them, the dead-end reversals' far side.
    for s in (((1, 2), W), ((1, 2), S), ((1, 5), E), ((1, 1), W), ((1, 6), E), ((0, 2), N)):
        assert not sim.is_decision_state[g.state_id(s)], s


def test_holding_states_count_back_from_a_junction_through_the_first_state_of_the_map():
    # A line up column 0 turns east at the corner (0, 0) into the switch J = (0, 1) (straight on east, or south down
    # column 1). Heading north on (0, 0) -- state id 0, the first of the map -- is the last cell before J; (1, 0)
    # and (2, 0) heading north are one and two cells further back.
    corner, switch = cell((N, E), (W, S)), cell((E, E), (E, S), (W, W), (N, W))
    grid = np.array([[corner, switch, HORIZONTAL, DEAD_END_EAST], [VERTICAL, VERTICAL, EMPTY, EMPTY],
                     [DEAD_END_SOUTH, DEAD_END_SOUTH, EMPTY, EMPTY]], dtype=np.uint16)
    g = Simulator(build_env(grid, [Train((1, 0), N, (0, 3))], 30)).graph
    assert g.state_id(((0, 0), N)) == 0 and g.is_junction_cell[1]
    last = {((0, 0), N), ((0, 2), W), ((1, 1), N)}
    assert states(g, holding_states(g, 1)) == last
    assert states(g, holding_states(g, 2)) == last | {((1, 0), N), ((0, 3), E), ((2, 1), S)}
    assert states(g, holding_states(g, 3)) == last | {((1, 0), N), ((0, 3), E), ((2, 1), S), ((2, 0), S),
                                                      ((0, 2), E), ((1, 1), S)}


def test_a_holding_decision_offers_planned_and_stop_only():
    sim = Simulator(build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 30))
    assert [d.kind for d in sim.pending] == [DecisionKind.DISPATCH]
    sim.step({0: DispatchAction.DISPATCH})
    (d,) = sim.pending
    assert sim.graph.state_of(int(sim.positions[0])) == ((1, 1), E)
    assert d.kind == DecisionKind.ROUTING and d.mask.tolist() == [True, False, True]
    with pytest.raises(InvalidActionError, match=r"train 0: routing action 1 is masked; mask=\[1, 0, 1\]"):
        sim.step({0: RoutingAction.DEVIATE})
    sim.step({0: RoutingAction.STOP})  # held one timestep, asked again in the same state
    assert sim.elapsed_steps == 3 and sim.graph.state_of(int(sim.positions[0])) == ((1, 1), E)
    sim.step({0: RoutingAction.PLANNED})
    assert sim.graph.state_of(int(sim.positions[0])) == ((1, 2), E)  # on the switch: a branch decision
    assert sim.pending[0].mask.tolist() == [True, True, True]


def test_the_paper_set_asks_only_at_the_switch():
    sim = Simulator(build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 30), options=SimOptions("decision_points"))
    sim.step({0: DispatchAction.DISPATCH})
    assert sim.elapsed_steps == 3 and sim.graph.state_of(int(sim.positions[0])) == ((1, 2), E)


def test_unknown_decision_set_is_refused_with_the_known_ones():
    env = build_env(rails.single_track(), [Train((0, 1), E, (0, 8))], 20)
    with pytest.raises(UnknownNameError, match="unknown decision set 'junctions'; known: " + ", ".join(DECISION_SETS)):
        Simulator(env, options=SimOptions("junctions"))
    from sb3_flatland.envs import RoutingView

    with pytest.raises(UnknownNameError, match="unknown decision set"):
        RoutingView(level=0, decision_set="junctions")
    with pytest.raises(ValueError, match="cells=0"):
        holding_states(Simulator(env).graph, 0)


def test_records_of_another_set_carry_its_name():
    assert controller_name("pp_decisions") == "pp_decisions"
    assert controller_name("pp_decisions", SimOptions("decision_points")) == "pp_decisions@decision_points"
    assert split_controller_name("pp_decisions@decision_points") == ("pp_decisions", SimOptions("decision_points"))
    assert split_controller_name("logs/a@b/model.zip") == ("logs/a@b/model.zip", SimOptions())
    assert controller_name("maze", SimOptions("single_signals", shield=True)) == "maze@single_signals,shield"
    assert split_controller_name("maze@single_signals,shield") == ("maze", SimOptions("single_signals", shield=True))
    assert split_controller_name("conflict_aware@shield") == ("conflict_aware", SimOptions(shield=True))


# ------------------------------------------------------------------------- holding leaves the switch free
def merge_rail() -> rails.Rail:
    """A main line with a switch ``J`` = (1, 2) whose branch leaves northwards to a dead-end track::

        col:  0   1   2   3   4   5
        row 0         +---+---|
        row 1 |---+---J---+---+---|

    Heading east at ``J`` a train may go straight or turn north into the branch; heading west it can only go
    straight (so for a westbound train ``J`` is no decision point).
    """
    switch_j = cell((E, E), (E, N), (W, W), (S, W))
    corner = cell((N, E), (W, S))
    grid = np.array([
        [EMPTY, EMPTY, corner, HORIZONTAL, DEAD_END_EAST, EMPTY],
        [DEAD_END_WEST, HORIZONTAL, switch_j, HORIZONTAL, HORIZONTAL, DEAD_END_EAST],
    ], dtype=np.uint16)
    return rails.Rail(grid, merge_rail.__doc__, {"J": (1, 2)})


def opposing_trains(decision_set: str) -> Simulator:
    # A runs west through J to (1, 0); B, later, east through J into the branch. They meet at J.
    trains = [Train((1, 4), W, (1, 0)), Train((1, 1), E, (0, 4), earliest_departure=3)]
    return Simulator(build_env(merge_rail(), trains, 30), options=SimOptions(decision_set))


def test_a_train_held_before_the_switch_lets_an_opposing_train_pass():
    sim = opposing_trains("signals")
    g = sim.graph
    held = []
    while not sim.done:
        acts = {}
        b = int(sim.positions[1])
        b_before_branch = sim.departure_step[1] < 0 or (b >= 0 and g.state_of(b)[0] in ((1, 1), (1, 2)))
        for d in sim.pending:
            if d.kind == DecisionKind.DISPATCH:
                acts[d.handle] = DispatchAction.DISPATCH
            elif d.handle == 0 and g.state_of(int(sim.positions[0]))[0] == (1, 3) and b_before_branch:
                acts[0] = RoutingAction.STOP  # A waits in the last cell before J until B has left J
                held.append(sim.elapsed_steps)
            else:
                acts[d.handle] = RoutingAction.PLANNED
        sim.step(acts)
    m = sim.metrics()
    assert held == [3, 4, 5] and m.n_arrived == 2 and m.n_deadlocked == 0
    assert [a.arrival_time for a in sim.env.agents] == [9, 8]


def test_with_decisions_only_on_switches_the_same_trains_deadlock_on_the_switch():
    sim = opposing_trains("decision_points")
    asked_a_on_map = []
    while not sim.done:
        asked_a_on_map += [sim.elapsed_steps for d in sim.pending if d.handle == 0 and d.kind == DecisionKind.ROUTING]
        sim.step({d.handle: 0 for d in sim.pending})  # Dispatch / Planned: the only way A can go
    # A cannot be held anywhere on the map: it runs onto J, where B (on (1, 1)) and A block each other.
    assert asked_a_on_map == []
    assert sim.metrics().n_deadlocked == 2 and sim.deadlock_step.tolist() == [4, 4]


# ---------------------------------------------------------------------------------- the pp_decisions expert
def test_the_expert_plans_a_queue_behind_a_broken_train_without_a_decision_there():
    # Single track, no junction: no on-map decision at all. Train 0 breaks down with train 1 right behind it;
    # train 2 waits off the map, so the planner sees the breakdown and replans (its dispatch decisions).
    trains = [Train((0, 1), E, (0, 8)), Train((0, 1), E, (0, 8)), Train((0, 1), E, (0, 8), earliest_departure=6)]
    sim = Simulator(build_env(rails.single_track(), trains, 40, malfunctions={(4, 0): 5}))
    expert = PPDecisionController(lns_time_s=0)
    kinds = []
    expert.reset(sim)
    while not sim.done:
        kinds += [d.kind for d in sim.pending]
        sim.step(expert.act(sim, sim.pending))
    assert set(kinds) == {DecisionKind.DISPATCH}
    stats = expert.planner.stats
    assert stats["malfunction_events"] == 1 and stats["replans"] == 1 and stats["full_replans"] == 0
    problem = expert.planner.problem
    p = expert.planner.paths[1]
    queue_waits = [k for k in range(len(p) - 1) if p.times[k + 1] - p.times[k] > 1 and not problem.can_wait[p.states[k]]]
    assert queue_waits  # the replanned path of train 1 waits behind train 0 where no decision exists
    arrivals = [a.arrival_time for a in sim.env.agents]
    assert arrivals[1] == arrivals[0] + 1 and arrivals[2] > arrivals[1] and sim.metrics().n_arrived == 3


@pytest.mark.parametrize("full", [False, True])
def test_partial_replanning_keeps_the_train_a_full_replanning_cancels(full):
    # Passing loop. A (eastbound) yields to C (westbound, less slack, planned first) on the siding. A breaks down
    # before C has departed. Replanning everyone from where they stand plans the trains on the map first: A takes
    # the main line and C, still off the map, no longer fits before T_max = 13 and is cancelled. Projection +
    # partial replanning keeps C's slot (C arrives at 12); A, the broken train, is the one that ends late.
    trains = [Train((1, 1), E, (1, 7)), Train((1, 6), W, (1, 0), earliest_departure=5)]
    sim = Simulator(build_env(rails.passing_loop(), trains, 13, malfunctions={(3, 0): 4}))
    expert = PPDecisionController(ordering="least_slack", lns_time_s=0, full_replan_on_malfunction=full)
    m = run_episode(expert, sim)
    arrivals = [a.arrival_time for a in sim.env.agents]
    assert expert.planner.stats["malfunction_events"] == 1 and m.n_deadlocked == 0
    if full:
        assert expert.planner.stats["full_replans"] == 1 and arrivals == [12, None] and m.n_cancelled == 1
    else:
        assert expert.planner.stats["full_replans"] == 0 and arrivals == [None, 12] and m.n_cancelled == 0


def test_pp_decisions_matches_flatland_level_pp_on_a_level():
    pp = make_controller("pp")
    flat = run_episode(pp, Simulator.from_level(2, 0, skip_steps=False))
    dec = run_episode(make_controller("pp_decisions"), Simulator.from_level(2, 0))
    # The planning is bounded by counts (no wall-clock LNS), so both carry out plans that deliver the same trains.
    assert dec.n_deadlocked == 0 and dec.n_arrived == flat.n_arrived
    assert dec.n_decisions > 0 and flat.n_decisions == 0


def test_pp_decisions_is_a_dispatcher_or_router_part_and_needs_a_skipping_simulator():
    ctrl = make_controller("pp_decisions+greedy")
    assert ctrl.dispatcher.kinds == frozenset({DecisionKind.DISPATCH})
    m = run_episode(ctrl, Simulator.from_level(0, 0))
    assert m.n_deadlocked == 0 and m.n_arrived == m.n_trains  # the plan's departures, greedy routes: all arrive
    with pytest.raises(ValueError, match="step-skipping"):
        PPDecisionController().reset(Simulator.from_level(0, 0, skip_steps=False))


def test_the_monolithic_view_offers_the_planned_move_and_stop_at_a_holding_decision():
    from sb3_flatland.sim.monolithic_actions import flatland_mask, to_decision_action

    sim = Simulator(build_env(rails.passing_loop(), [Train((1, 1), E, (1, 6))], 30))
    sim.step({0: DispatchAction.DISPATCH})
    (d,) = sim.pending  # holding decision at ((1, 1), E)
    assert flatland_mask(sim, d).tolist() == [False, False, True, False, True]  # MOVE_FORWARD, STOP_MOVING
    assert to_decision_action(sim, d, 2) == RoutingAction.PLANNED and to_decision_action(sim, d, 4) == RoutingAction.STOP
    with pytest.raises(InvalidActionError, match="Flatland action 1 is not allowed"):
        to_decision_action(sim, d, 1)
