"""Tests of prioritised planning (sb3_flatland.planning) and its controller on hand-made rails and seeded levels.

Expected times follow Flatland 4.3's rules at speed 1 (see tests/test_sim.py): a train with earliest departure
ED stands on its start cell at ``max(ED, 1) + 1`` at the earliest, then moves one cell per step and arrives at
the step it enters its target cell; a cell may be entered in the step its occupant leaves it (not head-on), a
target cell the step after an arrival.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from typing import Optional

import numpy as np
import pytest
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.controllers.pp import PrioritisedPlanningController
from sb3_flatland.evaluation import run_episode
from sb3_flatland.levels import get_level, make_env
from sb3_flatland.planning import (
    ORDERINGS,
    MCPSchedule,
    PlanningProblem,
    ReservationTable,
    Start,
    TimedPath,
    find_conflicts,
    plan_in_order,
    plan_with_search,
    priority_order,
    project,
    sipp,
)
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.sim.options import SimOptions

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, Train, build_env  # noqa: E402


# ------------------------------------------------------------------------------------------ helpers
def make_sim(rail, trains, t_max, malfunctions=None) -> Simulator:
    return Simulator(build_env(rail, trains, t_max, malfunctions=malfunctions), skip_steps=False)


def sid(sim: Simulator, cell: tuple[int, int], heading: int) -> int:
    return sim.graph.state_id((cell, heading))


def cells_of(sim: Simulator, path: TimedPath) -> list[tuple[int, int]]:
    return [sim.graph.state_of(s)[0] for s in path.states]


def run_logged(controller, sim: Simulator) -> tuple[list[Optional[int]], dict[tuple[int, int], list[int]]]:
    """Play the episode; return arrival times and, per cell, the trains in the order they were seen in it.

    Arrivals are not seen (a train leaves the map in the step it enters its target cell).
    """
    entered: dict[tuple[int, int], list[int]] = {}
    last = [-1] * sim.n_trains

    def log(s: Simulator) -> None:
        for h, p in enumerate(s.positions.tolist()):
            if p >= 0 and p >> 2 != (last[h] >> 2 if last[h] >= 0 else -1):
                entered.setdefault(s.graph.state_of(p)[0], []).append(h)
            last[h] = p

    controller.reset(sim)
    log(sim)
    while not sim.done:
        sim.step_raw(controller.flatland_actions(sim))
        log(sim)
    return [a.arrival_time for a in sim.env.agents], entered


def planned_orders(sim: Simulator, paths) -> dict[tuple[int, int], list[int]]:
    """Per cell, the trains in the order the plan has them enter it (arrivals left out, as in :func:`run_logged`)."""
    visits = sorted((t, h, sim.graph.state_of(s)[0]) for h, p in enumerate(paths) if p is not None
                    for s, t in zip(p.states[:-1], p.times[:-1]))
    out: dict[tuple[int, int], list[int]] = {}
    for _, h, c in visits:
        out.setdefault(c, []).append(h)
    return out


def assert_valid_plan(problem: PlanningProblem, paths) -> None:
    """Each path is a walk on the rail from the start to the target within the deadline, and they do not conflict."""
    assert find_conflicts(paths) == []
    for h, p in enumerate(paths):
        if p is None:
            continue
        assert p.from_off_map and p.states[0] == problem.start_state[h]
        assert p.times[0] >= problem.earliest_entry[h]
        assert problem.heuristics[h][p.states[-1]] == 0 and p.arrival <= problem.deadline
        for (s, t), (s2, t2) in zip(zip(p.states, p.times), zip(p.states[1:], p.times[1:])):
            assert s2 in problem.successors[s] and t2 > t
            assert problem.heuristics[h][s] > 0  # never passes its own target


def opposing_single_track(t_max: int = 40, **kw) -> Simulator:
    # Train 0 runs east (0,1) -> (0,8); train 1 runs west (0,8) -> (0,1) and starts on train 0's target cell.
    return make_sim(rails.single_track(), [Train((0, 1), E, (0, 8)), Train((0, 8), rails.W, (0, 1))], t_max, **kw)


# -------------------------------------------------------------------------------- reservations / SIPP
def test_safe_intervals_and_swap_bookkeeping():
    res = ReservationTable()
    assert res.safe_intervals(5) == [(0, 1 << 40, -2)]
    res.add(0, 5, 3, 6, from_cell=4)
    res.add(1, 5, 8, 9, from_cell=6)
    assert res.safe_intervals(5) == [(0, 3, 4), (6, 8, 6), (9, 1 << 40, -2)]
    assert res.interval_at(5, 7) == (6, 8, 6) and res.interval_at(5, 4) is None
    res.remove(0)
    assert res.safe_intervals(5) == [(0, 8, 6), (9, 1 << 40, -2)]


def test_find_conflicts_names_vertex_and_swap_conflicts():
    a = TimedPath([0, 4, 8], [2, 3, 4], True)  # cells 0, 1, 2
    b = TimedPath([9, 5, 1], [2, 3, 4], True)  # cells 2, 1, 0: meets a in cell 1 at time 3
    assert any("both in cell 1" in m for m in find_conflicts([a, b]))
    c = TimedPath([8, 4], [3, 4], True)  # cell 2 -> cell 1 at 4 while a goes cell 1 -> cell 2 at 4
    assert any("swap" in m for m in find_conflicts([a, c]))
    follower = TimedPath([0, 4], [3, 4], True)  # enters cell 0 at 3, the step a leaves it
    assert find_conflicts([a, follower]) == []


def test_sipp_second_train_waits_off_map_on_a_single_track():
    sim = opposing_single_track()
    problem = PlanningProblem.from_simulator(sim)
    paths, complete = plan_in_order(problem, [0, 1])
    assert complete
    p0, p1 = paths[0], paths[1]
    assert cells_of(sim, p0) == [(0, c) for c in range(1, 9)]
    assert p0.times == list(range(2, 10))  # no wait: on the map at 2, arrives at 9
    # Train 1 must not meet train 0 on the track, and its start cell is train 0's target: it waits off the
    # map and enters the step after train 0 arrived there.
    assert p1.dispatch_step == 9 and p1.times[0] == 10
    assert cells_of(sim, p1) == [(0, c) for c in range(8, 0, -1)]
    assert p1.times == list(range(10, 18)) and p1.arrival == 17
    assert find_conflicts([p0, p1]) == []


def test_sipp_following_onto_a_shared_start_cell():
    sim = make_sim(rails.single_track(), [Train((0, 1), E, (0, 8)), Train((0, 1), E, (0, 6))], 40)
    problem = PlanningProblem.from_simulator(sim)
    paths, _ = plan_in_order(problem, [0, 1])
    assert paths[0].times[:2] == [2, 3]
    assert paths[1].times[0] == 3 and paths[1].arrival == 8  # enters as train 0 leaves the start cell
    arrivals, _ = run_logged(PrioritisedPlanningController(ordering="earliest_departure"), make_sim(
        rails.single_track(), [Train((0, 1), E, (0, 8)), Train((0, 1), E, (0, 6))], 40))
    assert arrivals == [9, 8]


def test_sipp_head_on_swap_is_not_planned():
    # Train 0 stands in (0,4) heading east; a train in (0,5) heading west may not move in as train 0 moves out.
    sim = make_sim(rails.single_track(), [Train((0, 1), E, (0, 8))], 40)
    problem = PlanningProblem.from_simulator(sim)
    res = ReservationTable()
    a = TimedPath([sid(sim, (0, 4), E), sid(sim, (0, 5), E)], [3, 5], False)
    res.add_path(0, a)
    west = problem.heuristics[0]  # any heuristic with the target to the west works: use a custom one
    h_west = [1 << 40] * len(west)
    for c in range(1, 9):
        h_west[sid(sim, (0, c), rails.W)] = c - 1
    b = sipp(Start(sid(sim, (0, 5), rails.W), 4, on_map=True, first_move=5), problem.successors, h_west, res)
    # At 5 train 0 enters (0,5) from (0,4): train 1 must have left (0,5) westwards before, which it cannot
    # (swap at 5), and (0,5) is train 0's from then on: no path.
    assert b is None


def test_sipp_takes_the_passing_loop_when_that_beats_waiting():
    # Train 0 east (1,1) -> (1,6) on the main line; train 1 west (1,6) -> (1,1) starts on train 0's target.
    sim = make_sim(rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((1, 6), rails.W, (1, 1))], 40)
    problem = PlanningProblem.from_simulator(sim)
    paths, _ = plan_in_order(problem, [0, 1])
    assert cells_of(sim, paths[0]) == [(1, c) for c in range(1, 7)] and paths[0].arrival == 7
    # Waiting for train 0 (enter at 8 after its arrival at 7, main line) would arrive at 13; the siding
    # (2 cells longer) lets train 1 leave at once and arrive at 9.
    assert cells_of(sim, paths[1]) == [(1, 6), (1, 5), (0, 5), (0, 4), (0, 3), (0, 2), (1, 2), (1, 1)]
    assert paths[1].times == list(range(2, 10))
    arrivals, entered = run_logged(PrioritisedPlanningController(ordering="earliest_departure"), make_sim(
        rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((1, 6), rails.W, (1, 1))], 40))
    assert arrivals == [7, 9]


def test_sipp_must_wait_when_the_conflict_is_outside_the_loop():
    # Train 0 runs east to the east dead end (1,7); train 1 starts there (ready at 5) and runs west to (1,0).
    # When train 1 could enter (at 6) train 0 is on the single track east of the loop: train 1 must wait off
    # the map until train 0 has arrived on its start cell (at 8), then enter at 9.
    trains = [Train((1, 1), E, (1, 7)), Train((1, 7), E, (1, 0), earliest_departure=5)]
    sim = make_sim(rails.passing_loop(), trains, 40)
    problem = PlanningProblem.from_simulator(sim)
    paths, _ = plan_in_order(problem, [0, 1])
    assert paths[0].times == list(range(2, 9))
    assert paths[1].dispatch_step == 8 and paths[1].times == list(range(9, 17))
    assert cells_of(sim, paths[1]) == [(1, c) for c in range(7, -1, -1)]  # main line: the loop would not help
    arrivals, _ = run_logged(PrioritisedPlanningController(ordering="earliest_departure"), make_sim(rails.passing_loop(), trains, 40))
    assert arrivals == [8, 16]


def test_infeasible_train_is_cancelled_and_never_dispatched():
    # Alone, the train needs 1 + 7 = 8 steps after becoming ready at 1: arrival 9 > T_max 8.
    sim = make_sim(rails.single_track(), [Train((0, 1), E, (0, 8))], 8)
    ctrl = PrioritisedPlanningController()
    m = run_episode(ctrl, sim)
    assert ctrl.stats["cancelled"] == 1 and m.cancelled_rate == 1.0 and sim.departure_step.tolist() == [-1]
    # Made infeasible by another train: train 1 would arrive at 17 > 12.
    sim = opposing_single_track(t_max=12)
    ctrl = PrioritisedPlanningController(ordering="earliest_departure")
    ctrl.reset(sim)
    assert ctrl.paths[0] is not None and ctrl.paths[1] is None
    m = run_episode(ctrl, sim)
    assert m.success_rate == 0.5 and sim.departure_step.tolist()[1] == -1


def test_controller_executes_the_plan_exactly_without_malfunctions():
    arrivals, entered = run_logged(PrioritisedPlanningController(ordering="earliest_departure"), opposing_single_track())
    assert arrivals == [9, 17]
    assert entered[(0, 4)] == [0, 1]
    assert entered[(0, 8)] == [1]  # train 0 vanishes on arrival there: never seen on the map


def test_unknown_ordering_raises_value_error_naming_it():
    sim = opposing_single_track()
    problem = PlanningProblem.from_simulator(sim)
    with pytest.raises(ValueError, match="'fifo'"):
        priority_order("fifo", problem)
    with pytest.raises(ValueError, match="'fifo'"):
        PrioritisedPlanningController(ordering="fifo")
    with pytest.raises(ValueError, match="'fifo'"):
        plan_with_search(problem, "fifo")


@pytest.fixture(scope="module")
def level1_problem() -> PlanningProblem:
    return PlanningProblem.from_simulator(Simulator.from_level(1, 0, skip_steps=False))


@pytest.mark.parametrize("ordering", ORDERINGS)
def test_every_ordering_gives_a_valid_plan(level1_problem, ordering):
    order = priority_order(ordering, level1_problem)
    assert sorted(order) == list(range(level1_problem.n_trains))
    result = plan_with_search(level1_problem, ordering)
    assert_valid_plan(level1_problem, result.paths)
    assert result.order == order and -result.score[0] == sum(p is not None for p in result.paths) > 0


def test_random_order_search_keeps_the_best_plan(level1_problem):
    base = plan_with_search(level1_problem, "shortest_first")
    best = plan_with_search(level1_problem, "shortest_first", n_random_orders=5, seed=3)
    assert best.score <= base.score and best.score == min(best.scores)
    assert_valid_plan(level1_problem, best.paths)
    again = plan_with_search(level1_problem, "shortest_first", n_random_orders=5, seed=3)
    assert again.order == best.order  # deterministic


def test_time_budget_cancels_the_unplanned_trains(level1_problem):
    result = plan_with_search(level1_problem, "longest_first", n_random_orders=100, time_budget_s=1e-9)
    assert result.budget_exceeded and all(p is None for p in result.paths)


# ------------------------------------------------------------------------------------------ MCP
def test_mcp_follows_a_train_out_of_a_cell_and_waits_for_the_order():
    a = TimedPath([0, 4, 8], [2, 3, 4], True)  # cells 0, 1, 2
    b = TimedPath([0, 4, 8], [3, 4, 5], True)  # right behind a
    sched = MCPSchedule([a, b])
    assert sched.moving(1, lambda h: True) == [0]  # b may not enter cell 0 before a
    sched.progress = [0, -1]
    assert sched.moving(2, lambda h: True) == [0, 1]  # b follows a into cell 0 as a moves out
    assert sched.moving(2, lambda h: h == 1) == []  # a cannot move: b must wait
    # Projection with a broken for 3 more steps: a stands in cell 1 until 6 at the earliest... b behind it.
    sched.progress = [1, 0]
    proj = project(sched, 3, [7, 0])
    assert proj[0].times == [3, 7] and proj[1].times == [3, 7, 8]


def test_mcp_keeps_cell_orders_and_never_deadlocks_under_a_malfunction():
    # Passing loop, opposing trains: train 0 on the main line, train 1 through the siding. Train 0 breaks
    # down before the loop; a time-table executor would send train 1 back onto the main line into it
    # (head-on deadlock); MCP holds train 1 at the loop until train 0 has passed.
    trains = [Train((1, 1), E, (1, 6)), Train((1, 6), rails.W, (1, 1))]
    ctrl = PrioritisedPlanningController(ordering="earliest_departure", replan=False)
    sim = make_sim(rails.passing_loop(), trains, 60, malfunctions={(3, 0): 10})
    ctrl.reset(sim)
    orders = planned_orders(sim, ctrl.paths)
    arrivals, entered = run_logged(ctrl, make_sim(rails.passing_loop(), trains, 60, malfunctions={(3, 0): 10}))
    m_sim = make_sim(rails.passing_loop(), trains, 60, malfunctions={(3, 0): 10})
    m = run_episode(PrioritisedPlanningController(ordering="earliest_departure", replan=False), m_sim)
    assert m.success_rate == 1.0 and m.deadlock_rate == 0.0
    assert all(a is not None for a in arrivals) and arrivals[0] > 7  # delayed, not deadlocked
    for c, order in entered.items():
        assert order == orders[c], f"cell {c}: entered {order}, planned {orders[c]}"


@pytest.mark.parametrize("seed", [0, 1])
def test_mcp_survives_frequent_malfunctions_on_a_level(seed):
    level = dataclasses.replace(get_level(1), malfunction_interval=40, name="malf40")
    for replan in (False, True):
        sim = Simulator(make_env(level, seed), skip_steps=False)
        ctrl = PrioritisedPlanningController(replan=replan, lns_time_s=0)  # no time-bounded search: deterministic
        m = run_episode(ctrl, sim)
        assert m.deadlock_rate == 0.0 and ctrl.stats["malfunction_events"] > 0
        assert ctrl.stats["full_replans"] == 0  # the trains never left the plan


# ---------------------------------------------------------------------------------------- replanning
def fork_trains() -> list[Train]:
    # Both trains run west from the ends of the fork's branches to (1,0) and merge at F = (1,2).
    return [Train((0, 4), E, (1, 0)), Train((2, 4), E, (1, 0))]


def test_replanning_lets_the_train_behind_a_broken_one_go_first():
    t_max = 20
    malf = {(4, 0): 30}  # train 0 breaks on (0,3) for 30 steps
    sim = make_sim(rails.fork(), fork_trains(), t_max)
    ctrl = PrioritisedPlanningController(ordering="earliest_departure")
    ctrl.reset(sim)
    assert [p.arrival for p in ctrl.paths] == [7, 8]  # train 1 follows train 0 through F
    no_replan, _ = run_logged(PrioritisedPlanningController(ordering="earliest_departure", replan=False),
                              make_sim(rails.fork(), fork_trains(), t_max, malfunctions=malf))
    assert no_replan == [None, None]  # train 1 waits at F for train 0 past T_max
    ctrl = PrioritisedPlanningController(ordering="earliest_departure", replan=True)
    with_replan, _ = run_logged(ctrl, make_sim(rails.fork(), fork_trains(), t_max, malfunctions=malf))
    assert with_replan[1] is not None and with_replan[1] <= 9 and with_replan[0] is None
    assert ctrl.stats["replans_accepted"] == 1


def test_replanning_keeps_plans_conflict_free_on_a_level():
    level = dataclasses.replace(get_level(2), malfunction_interval=60, name="malf60")
    sim = Simulator(make_env(level, 0), skip_steps=False)
    ctrl = PrioritisedPlanningController(lns_time_s=0)
    ctrl.reset(sim)
    checked = 0
    while not sim.done:
        acts = ctrl.flatland_actions(sim)
        assert find_conflicts(ctrl.paths) == []
        checked += 1
        sim.step_raw(acts)
    assert ctrl.stats["replans"] > 0 and sim.metrics().deadlock_rate == 0.0


# -------------------------------------------------------------------------------------------- expert
def test_decision_actions_follow_the_plan():
    # Decision-level simulator (step skipping): the expert's answers deliver both trains as planned.
    trains = [Train((1, 1), E, (1, 6)), Train((1, 6), rails.W, (1, 1))]
    sim = Simulator(build_env(rails.passing_loop(), trains, 40), skip_steps=True)
    ctrl = PrioritisedPlanningController(ordering="earliest_departure")
    answers = []
    while not sim.done:
        acts = {d.handle: ctrl.decision_action(sim, d) for d in sim.pending}
        answers += [(sim.elapsed_steps, d.handle, d.kind, acts[d.handle]) for d in sim.pending]
        sim.step(acts)
    assert [a.arrival_time for a in sim.env.agents] == [7, 9]
    # Train 1 turns into the siding at M: the alternative to the shortest path.
    routing = [(t, h, a) for t, h, k, a in answers if k == DecisionKind.ROUTING]
    assert (3, 1, RoutingAction.DEVIATE) in routing and (3, 0, RoutingAction.PLANNED) in routing
    dispatch = [(t, h, a) for t, h, k, a in answers if k == DecisionKind.DISPATCH]
    assert (1, 0, DispatchAction.DISPATCH) in dispatch and (1, 1, DispatchAction.DISPATCH) in dispatch
    assert ctrl.stats["full_replans"] == 0


def test_decision_actions_wait_off_the_map():
    sim = Simulator(build_env(rails.single_track(), [Train((0, 1), E, (0, 8)), Train((0, 8), rails.W, (0, 1))], 40),
                    skip_steps=True)
    ctrl = PrioritisedPlanningController(ordering="earliest_departure")
    dispatched = None
    while not sim.done:
        acts = {d.handle: ctrl.decision_action(sim, d) for d in sim.pending}
        if acts.get(1) == DispatchAction.DISPATCH and dispatched is None:
            dispatched = sim.elapsed_steps
        sim.step(acts)
    assert dispatched == 9 and [a.arrival_time for a in sim.env.agents] == [9, 17]


def test_named_controller_runs_a_level_episode():
    from pathlib import Path

    from sb3_flatland.evaluation import evaluate_episode, read_records

    record = evaluate_episode("pp", 2, 0)
    assert record.controller == "pp" and record.metrics.deadlock_rate == 0.0
    # The same episode as the committed results row (the planning is bounded by counts, not by wall time).
    (row,) = [r for r in read_records(Path(__file__).resolve().parent.parent / "results" / "pp.csv")
              if r["controller"] == "pp" and r["level"] == "2" and r["seed"] == 0]
    m = record.metrics.as_dict()
    for k in ("success_rate", "n_arrived", "n_cancelled", "elapsed_steps", "total_reward"):
        assert float(row[k]) == float(m[k]), k


# ------------------------------------------------------------------------------------- LNS and speeds
def test_lns_never_makes_the_plan_worse_and_keeps_it_valid():
    from sb3_flatland.planning.lns import improve_lns
    from sb3_flatland.planning import plan_score

    problem = PlanningProblem.from_simulator(Simulator.from_level(3, 1, skip_steps=False))
    base = plan_with_search(problem, "shortest_first")  # a weak ordering leaves trains to fit in
    assert base.score == plan_score(base.paths, problem.deadline)
    assert -base.score[0] < problem.n_trains  # trains it does not deliver: room for LNS to improve
    paths, iterations, accepted = improve_lns(problem, base.paths, time_budget_s=600, seed=0, max_iterations=15)
    assert iterations == 15 and accepted > 0
    assert plan_score(paths, problem.deadline)[0] < base.score[0]  # more trains delivered
    assert_valid_plan(problem, paths)


def test_fractional_speed_trains_arrive_as_planned():
    # Speed 1/2 east, speed 1/3 west on one track: each stays 2 (3) steps per cell; the slower one goes first.
    trains = [Train((0, 1), E, (0, 6), speed=0.5), Train((0, 6), rails.W, (0, 1), speed=1 / 3)]
    sim = make_sim(rails.single_track(), trains, 60)
    ctrl = PrioritisedPlanningController()
    ctrl.reset(sim)
    assert [p.times for p in ctrl.paths] == [[18, 20, 22, 24, 26, 28], [2, 5, 8, 11, 14, 17]]
    arrivals, _ = run_logged(PrioritisedPlanningController(), make_sim(rails.single_track(), trains, 60))
    assert arrivals == [28, 17]


@pytest.mark.parametrize("decision_set", ["decision_points", "signals"])
def test_decision_level_plans_stop_only_in_decision_states_or_in_a_queue(decision_set):
    sim = Simulator(make_env(3, 0), skip_steps=False, options=SimOptions(decision_set))
    problem = PlanningProblem.from_simulator(sim, wait_at_decisions_only=True)
    assert problem.can_wait == sim.is_decision_state.tolist()
    result = plan_with_search(problem, "longest_first")
    assert_valid_plan(problem, result.paths)
    queued = 0
    for h, p in enumerate(result.paths):
        if p is None:
            continue
        others = ReservationTable()
        others.add_paths((g, q) for g, q in enumerate(result.paths) if g != h)
        for k in range(len(p) - 1):
            if p.times[k + 1] - p.times[k] > 1 and not problem.can_wait[p.states[k]]:
                # Not a decision state: the train ahead holds the next cell until the train moves in.
                end = others.queue_end(p.states[k + 1] >> 2, p.times[k] + 1, p.states[k] >> 2)
                assert end == p.times[k + 1], (h, k)
                queued += 1
    assert queued > 0  # level 3 has queues: the check above is not vacuous


def test_controller_attached_mid_episode_replans_from_the_current_state():
    from sb3_flatland.registry import make_controller

    sim = Simulator.from_level(2, 1, skip_steps=False)
    dla = make_controller("dla")
    dla.reset(sim)
    for _ in range(15):
        sim.step_raw(dla.flatland_actions(sim))
    assert (sim.positions >= 0).any()
    ctrl = PrioritisedPlanningController(lns_time_s=0)
    acts = ctrl.flatland_actions(sim)  # first call: plans from where the trains stand
    blocked = [(c, sim.elapsed_steps, 1 << 40) for c in ctrl.parked.values()]
    assert ctrl.stats["full_replans"] == 1 and find_conflicts(ctrl.paths, blocked) == []
    on_map = np.flatnonzero(sim.positions >= 0).tolist()
    assert all(ctrl.paths[h] is not None and ctrl.paths[h].states[0] == sim.positions[h] for h in on_map if h not in ctrl.parked)
    assert set(acts) == {h for h in range(sim.n_trains) if sim.train_states[h] != TrainState.DONE}
    while not sim.done:
        sim.step_raw(ctrl.flatland_actions(sim))
    assert ctrl.stats["full_replans"] == 1
