"""Plan repair (sb3_flatland.planning.repair): pp_decisions keeps a deliverable plan when its answers are overruled.

Hand-made passing loop (tests/rails.py): A runs east on the main line from step 1, B runs west from step 3 and
is planned through the siding, C runs east from step 8 on the main line behind them. Without interference
A arrives at 8, B at 12, C at 18. Times follow Flatland 4.3 at speed 1 (see tests/test_sim.py).
"""

from __future__ import annotations

import os
import sys

import pytest

from sb3_flatland.controllers import PPDecisionController, PrioritisedPlanningController
from sb3_flatland.registry import make_controller
from sb3_flatland.planning import MCPSchedule, find_conflicts, project
from sb3_flatland.planning.repair import best_repair, repair_by_precedence, repair_plan
from sb3_flatland.sim.decisions import DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, Train, W, build_env  # noqa: E402

ABC = [Train((1, 1), E, (1, 7)), Train((1, 6), W, (1, 0), earliest_departure=3),
       Train((1, 1), E, (1, 7), earliest_departure=8)]


def overruled(trains, forced: dict, repair: bool = True, tmax: int = 24, malfunctions=None):
    """Play the expert, answering ``forced[(step, train)]`` instead of it there; check the plan after every step.

    :return: (simulator at the end, expert, the expert's first plan).
    """
    sim = Simulator(build_env(rails.passing_loop(), trains, tmax, malfunctions=malfunctions))
    expert = PPDecisionController(repair=repair)
    expert.reset(sim)
    first = expert.planner.paths
    while not sim.done:
        pending = sim.pending
        answers = expert.act(sim, pending)
        planner = expert.planner
        held = [(c, sim.elapsed_steps, 1 << 40) for c in planner.parked.values()]
        assert find_conflicts(planner.paths, held) == [], sim.elapsed_steps  # the repaired plan stays valid
        for d in pending:
            answers[d.handle] = forced.get((sim.elapsed_steps, d.handle), answers[d.handle])
        sim.step(answers)
    return sim, expert, first


def arrivals(sim: Simulator) -> list:
    return [a.arrival_time for a in sim.env.agents]


def test_unperturbed_the_expert_never_repairs():
    sim, expert, _ = overruled(ABC, {})
    assert arrivals(sim) == [8, 12, 18]
    st = expert.planner.stats
    assert st["repairs"] == st["retimings"] == st["full_replans"] == 0


def test_a_deviation_is_repaired_and_the_undisturbed_train_keeps_its_plan():
    # A takes the siding at S (step 3) where B is planned to come the other way: the repair sends B down the main
    # line and leaves C's plan exactly as it was; nobody is cancelled, nobody deadlocks.
    sim, expert, first = overruled(ABC, {(3, 0): int(RoutingAction.DEVIATE)})
    assert arrivals(sim) == [10, 10, 18] and sim.metrics().n_deadlocked == 0
    st = expert.planner.stats
    assert st["repairs"] == 1 and st["full_replans"] == 0 and st["repair_cancelled"] == 0
    c_path = expert.planner.schedule.paths[2]
    assert (c_path.states, c_path.times) == (first[2].states, first[2].times)


def test_replanning_everyone_instead_moves_the_undisturbed_train_too():
    sim, expert, _ = overruled(ABC, {(3, 0): int(RoutingAction.DEVIATE)}, repair=False)
    assert arrivals(sim) == [10, 10, 16]
    assert expert.planner.stats["full_replans"] == 1 and expert.planner.stats["repairs"] == 0


def test_an_early_departure_is_repaired():
    # C is dispatched at step 8, four steps before its plan: it runs on the main line behind A and arrives first
    # of all; B, planned through the siding, still arrives.
    sim, expert, _ = overruled(ABC, {(8, 2): int(DispatchAction.DISPATCH)})
    assert arrivals(sim) == [8, 13, 15] and sim.metrics().n_deadlocked == 0
    assert expert.planner.stats["repairs"] == 1 and expert.planner.stats["full_replans"] == 0


def test_a_train_run_when_its_plan_held_it_queues_and_everyone_arrives():
    # A breaks down on the main line; C (departing at 1) is held at the signal before S. Run anyway at step 5 it
    # queues behind A (Flatland holds it), and the plan absorbs it: the arrivals of the unperturbed run.
    trains = [ABC[0], ABC[1], Train((1, 1), E, (1, 7), earliest_departure=1)]
    breakdown = {(4, 0): 5}
    base, _, _ = overruled(trains, {}, tmax=30, malfunctions=breakdown)
    sim, expert, _ = overruled(trains, {(5, 2): int(RoutingAction.PLANNED)}, tmax=30, malfunctions=breakdown)
    assert arrivals(base) == arrivals(sim) == [13, 12, 14] and sim.metrics().n_deadlocked == 0
    assert expert.planner.stats["full_replans"] == 0


@pytest.mark.parametrize("repair, expected", [(True, [9, 13, 15]), (False, [9, 13, 19])])
def test_a_dispatch_not_taken_is_retimed_and_the_train_after_it_still_departs_early(repair, expected):
    # B's dispatch is refused at step 3. Re-timed, B leaves a step later and C keeps its earlier slot (15); without
    # the re-timing MCP keeps the old cell orders and C waits for B (19).
    sim, expert, _ = overruled(ABC, {(3, 1): int(DispatchAction.WAIT)}, repair=repair)
    assert arrivals(sim) == expected and sim.metrics().n_cancelled == 0
    assert expert.planner.stats["retimings"] == (1 if repair else 0)


# ------------------------------------------------------------------------------------ the functions themselves
@pytest.fixture
def deviated():
    """The expert's state right after A took the siding: (problem, kept paths, A, current states, free_at, rank, now)."""
    sim = Simulator(build_env(rails.passing_loop(), ABC, 24))
    expert = PPDecisionController()
    expert.reset(sim)
    while sim.elapsed_steps < 3:
        sim.step(expert.act(sim, sim.pending))
    sim.step({**expert.act(sim, sim.pending), 0: int(RoutingAction.DEVIATE)})
    planner = expert.planner
    sched = planner.schedule
    now = sim.elapsed_steps
    rest = MCPSchedule([None if h == 0 else p for h, p in enumerate(sched.paths)], sched.progress)
    kept = project(rest, now, [now + 1] * 3)
    return planner.problem, kept, sim.positions.tolist(), [now + 1] * 3, planner.rank.tolist(), now


@pytest.mark.parametrize("repair", [repair_plan, repair_by_precedence, best_repair])
def test_every_repair_puts_the_deviated_train_back_conflict_free(deviated, repair):
    problem, kept, current, free_at, rank, now = deviated
    result = repair(problem, kept, [0], current, free_at, rank, now)
    assert result is not None and result.parked == []
    assert all(p is not None for p in result.paths) and find_conflicts(result.paths) == []
    assert result.paths[0].states[0] == current[0] and result.paths[0].times[0] == now  # from where it stands
    assert 0 in result.affected and 2 not in result.affected  # C is untouched
    assert result.paths[2] is kept[2]


def test_the_trains_through_the_cell_of_a_train_held_for_good_are_replanned(deviated):
    # B, standing on (1, 6), holds its cell forever: C's kept path runs through it, so C is replanned too (and,
    # as (1, 6) is the only way to C's target, cancelled); the result leaves the held cell alone.
    problem, kept, current, free_at, rank, now = deviated
    kept = [kept[0], None, kept[2]]
    held = current[1] >> 2
    assert held in {s >> 2 for s in kept[2].states}
    result = repair_plan(problem, kept, [0], current, free_at, rank, now, parked=[(1, held)])
    assert 2 in result.affected and 1 not in result.affected
    assert result.paths[2] is None and result.parked == [0]  # A cannot pass B either: it holds its cell
    assert find_conflicts(result.paths, [(held, now, 1 << 40), (current[0] >> 2, now, 1 << 40)]) == []


# ------------------------------------------------------------------------------- the same plan on any machine
def test_the_plan_does_not_depend_on_wall_clock_budgets_the_iteration_budget_binds_first():
    def plan(**kw) -> list:
        ctrl = PrioritisedPlanningController(lns_iterations=10, **kw)
        ctrl.reset(Simulator.from_level(3, 0, skip_steps=False))
        assert ctrl.stats["lns_iterations"] == 10
        return [None if p is None else (p.states, p.times) for p in ctrl.paths]

    assert plan() == plan(lns_time_s=60.0, time_budget_s=120.0) == plan(lns_time_s=600.0)


@pytest.mark.parametrize("kw, needle", [
    ({"lns_iterations": -1}, "lns_iterations=-1 must be >= 0"),
    ({"lns_time_s": -1.0}, "lns_time_s=-1.0 must be >= 0"),
    ({"time_budget_s": 0.0}, "time_budget_s=0.0 must be > 0"),
])
def test_bad_budgets_raise(kw, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(")):
        PrioritisedPlanningController(**kw)


def test_the_old_expert_stays_selectable():
    old = make_controller("pp_decisions_full_replan")
    assert old.name == "pp_decisions_full_replan" and old.planner.repair is False
    assert make_controller("pp_decisions").planner.repair is True
