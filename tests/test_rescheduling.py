"""The rescheduler (sb3_flatland.planning.problem.Rescheduling, the ``rescheduler`` controller): trains on the map
planned leaders first, a train without a path holding its cell only for a while against them.

Hand-made rails (tests/rails.py); times follow Flatland 4.3 at speed 1 (see tests/test_sim.py). States are
``cell * 4 + heading`` with ``cell = row * width + col``.
"""

from __future__ import annotations

import os
import sys
import warnings

import pytest

from sb3_flatland.evaluation import play_out
from sb3_flatland.planning import INF_TIME
from sb3_flatland.planning.problem import PlanningProblem, Rescheduling
from sb3_flatland.planning.replanning import leaders_first, plan_on_map
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, N, Train, W, build_env  # noqa: E402

SHIELD = SimOptions(shield=True)


def state(rail: rails.Rail, row: int, col: int, heading: int) -> int:
    return (row * rail.width + col) * 4 + heading


def problem(rail: rails.Rail, trains, rescheduling=None, tmax: int = 60) -> PlanningProblem:
    sim = Simulator(build_env(rail, trains, tmax), options=SHIELD)
    return PlanningProblem.from_simulator(sim, wait_at_decisions_only=True, rescheduling=rescheduling)


def test_hold_steps_must_be_positive():
    assert Rescheduling().hold_steps == 20
    with pytest.raises(ValueError, match="hold_steps=0"):
        Rescheduling(0)


# ------------------------------------------------------------------------------------------------ leaders first
def test_a_queue_is_planned_front_to_back_whatever_the_given_order():
    # Three trains heading east on the passing loop's main line, at columns 1, 3 and 4, all for (1, 7): each
    # stands on the routes of the trains behind it.
    rail = rails.passing_loop()
    trains = [Train((1, 1), E, (1, 7)), Train((1, 3), E, (1, 7)), Train((1, 4), E, (1, 7))]
    prob = problem(rail, trains)
    current = [state(rail, 1, 1, E), state(rail, 1, 3, E), state(rail, 1, 4, E)]
    assert leaders_first(prob, [0, 1, 2], current) == [2, 1, 0]
    assert leaders_first(prob, [2, 0, 1], current) == [2, 1, 0]
    # Only the trains asked about are ordered; the others do not count as leaders.
    assert leaders_first(prob, [0, 1], current) == [1, 0]


def test_trains_that_are_nobodys_leader_keep_the_given_order():
    # Two trains on separate lines: neither stands on the other's route.
    rail = rails.two_tracks()
    trains = [Train((0, 1), E, (0, 8)), Train((1, 1), E, (1, 8))]
    prob = problem(rail, trains)
    current = [state(rail, 0, 1, E), state(rail, 1, 1, E)]
    assert leaders_first(prob, [0, 1], current) == [0, 1]
    assert leaders_first(prob, [1, 0], current) == [1, 0]


def test_a_cycle_of_leaders_is_broken_at_the_first_train_of_the_given_order():
    # Clockwise on the 3x3 ring each train's target lies beyond the other, so each stands on the other's route.
    rail = rails.ring()
    trains = [Train((0, 1), E, (2, 1)), Train((2, 1), W, (0, 1))]
    prob = problem(rail, trains)
    current = [state(rail, 0, 1, E), state(rail, 2, 1, W)]
    assert leaders_first(prob, [0, 1], current) == [0, 1]
    assert leaders_first(prob, [1, 0], current) == [1, 0]


# ------------------------------------------------------------------------------------------ a train without a path
# The trap spur's ring: A stands at (0, 3) clockwise, and its target on the main line cannot be reached from there;
# B stands behind it at (0, 2), for (1, 3), the cell after A's: its only way runs through A's cell.
TRAP = rails.trap_spur()
A_AND_B = [Train((0, 3), E, (3, 7)), Train((0, 2), N, (1, 3))]
A_AND_B_AT = [state(TRAP, 0, 3, E), state(TRAP, 0, 2, N)]
NOW = 10


def test_without_rescheduling_a_train_without_a_path_blocks_the_train_behind_it_for_ever():
    prob = problem(TRAP, A_AND_B)
    res, planned, failed = plan_on_map(prob, [1, 0], A_AND_B_AT, [NOW + 1] * 2, NOW, 10_000)
    assert sorted(failed) == [0, 1] and planned == {}


@pytest.mark.parametrize("hold", [5, 20])
def test_a_train_without_a_path_holds_its_cell_hold_steps_against_the_trains_on_the_map(hold):
    prob = problem(TRAP, A_AND_B, Rescheduling(hold))
    res, planned, failed = plan_on_map(prob, [1, 0], A_AND_B_AT, [NOW + 1] * 2, NOW, 10_000)
    assert failed == [0]
    b = planned[1]
    a_cell, b_cell, b_target = A_AND_B_AT[0] >> 2, A_AND_B_AT[1] >> 2, (1 * TRAP.width + 3)
    # B waits where it stands until A's hold ends, enters A's cell then and its target one step later.
    assert [s >> 2 for s in b.states] == [b_cell, a_cell, b_target]
    assert b.times == [NOW, NOW + hold, NOW + hold + 1] and b.arrival == NOW + hold + 1
    # For whatever is planned after (the trains still to depart), A holds its cell for ever.
    assert (NOW, INF_TIME, 0, -1) in res.reservations(a_cell)


# ------------------------------------------------------------------------------------------------- taking over
# The passing loop (rails.passing_loop): A heads east from (1, 1) for (1, 7), B west from (1, 6) for (1, 0), and C
# leaves (1, 1) behind A from step 2. Shielded greedy sends A and C along the main line and holds B at its end.
JAM = [Train((1, 1), E, (1, 7)), Train((1, 6), W, (1, 0)), Train((1, 1), E, (1, 7), earliest_departure=2)]


def finished_by(then: str, at: int = 3) -> list:
    """Arrival times when shielded greedy drives the jam until step ``at`` and ``then`` takes over."""
    sim = Simulator(build_env(rails.passing_loop(), JAM, 40), options=SHIELD)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = make_controller("greedy")
        first.reset(sim)
        play_out(first, sim, until=at)
        assert [int(p) >> 2 for p in sim.positions] == [10, -1, 9]  # A at (1, 2), C behind it, B not yet in
        if sim.shield.release():  # greedy told the shield nothing; a take-over forgets what the first told it
            sim.refresh_masks()
        controller = make_controller(then)
        controller.reset(sim)
        play_out(controller, sim)
    return [a.arrival_time for a in sim.env.agents]


def test_the_rescheduler_takes_over_a_jam_and_delivers_every_train_first():
    # B is sent through the siding while A and C run on: B arrives at 12, where greedy's B waits until 15 and plain
    # pp_decisions, taking over, delays everyone.
    assert finished_by("rescheduler") == [8, 12, 9]
    assert finished_by("greedy") == [8, 15, 9]
    assert finished_by("pp_decisions") == [11, 15, 12]


def test_the_rescheduler_is_registered_as_an_expert_with_its_parts():
    controller = make_controller("rescheduler")
    planner = controller.planner
    assert planner.rescheduling == Rescheduling() and planner.retry_cancelled and controller.tell_shield
    assert "rescheduling=Rescheduling(hold_steps=20)" in repr(planner)
    # As one layer's part (DISPATCHER+ROUTER) it plans the same way.
    assert make_controller("rescheduler+greedy").dispatcher.planner.rescheduling == Rescheduling()
    assert make_controller("conflict_aware+rescheduler").router.planner.rescheduling == Rescheduling()
