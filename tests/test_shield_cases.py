"""The shield's (sim/shield.py) cases that tests/test_shield.py leaves out, on hand-made rails with exact outcomes:
the priority groups (trains on the map before trains waiting to depart), a train standing at a hold without a
pending decision (broken down, or passing it at a fractional speed), malfunctions (a broken-down train committed to
a run, one breaking down inside it, one broken down off the map), fractional speeds, two trains at one start, the
ring and the trap spur of tests/rails.py; and random allowed answers on them never deadlock.

Movement facts used below (shared/DESIGN.md, and tests/rails.py for the malfunction schedule): a train dispatched at
step t stands on its start cell at t + 1 and moves one cell per step (at speed 1/k: k steps per cell); a train may
enter a cell another one leaves in the same step, a start cell included; two trains cannot enter one cell in the same
step (the lower handle goes); a target cell is free again the step after an arrival. A breakdown scheduled as
``{(t, h): d}`` hits train h in the step from t - 1 to t: it does not move in that step nor in the d - 1 after it.

On the fork (``rails.fork(6)``: stem (1, 0)-(1, 5), switch F = (1, 6), branches (0, 6)-(0, 8) and (2, 6)-(2, 8)) the
holds are the last two cells before F on each line: (1, 4), (1, 5) eastbound, (2, 7), (2, 6) and (0, 7), (0, 6)
westbound. A westbound train at (2, 6) that moves runs through F and along the whole stem (no hold is left on its way),
so that is its stretch; standing at (2, 6) it is committed only to the edge into F, which the stem does not contain.

Each log is ``(timestep, [(handle, kind letter, mask)])`` of every timestep with a pending decision (masks: dispatch
``[Dispatch, Wait]``, routing ``[Planned, Deviate, Stop]``); the controller is greedy under the shield (go wherever
allowed, else hold).
"""

from __future__ import annotations

import os
import sys

import pytest

from sb3_flatland.controllers import RandomController
from sb3_flatland.evaluation import run_episode
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, N, S, W, Train, build_env  # noqa: E402

GO = {DecisionKind.DISPATCH: int(DispatchAction.DISPATCH), DecisionKind.ROUTING: int(RoutingAction.PLANNED)}


def eager(sim: Simulator) -> dict[int, int]:
    """Dispatch and follow the plan wherever the mask allows it, else hold."""
    return {d.handle: d.or_hold(GO[d.kind]) for d in sim.pending}


def shielded(rail, trains, steps: int = 60, malfunctions=None) -> Simulator:
    return Simulator(build_env(rail, trains, steps, malfunctions=malfunctions), options=SimOptions(shield=True))


def play(sim: Simulator) -> list[tuple[int, list]]:
    log = []
    while not sim.done:
        log.append((sim.elapsed_steps, [(d.handle, d.kind.name[0], d.mask.astype(int).tolist()) for d in sim.pending]))
        sim.step(eager(sim))
    return log


def outcome(sim: Simulator) -> tuple[list, tuple]:
    """Arrival steps, and (arrived, deadlocked, shield holds, malfunctions)."""
    m = sim.metrics()
    return [a.arrival_time for a in sim.env.agents], (m.n_arrived, m.n_deadlocked, m.n_shield_holds, m.n_malfunctions)


def masked(handle: int, kind: str, steps) -> list:
    return [(t, [(handle, kind, [0, 1] if kind == "D" else [0, 0, 1])]) for t in steps]


# ------------------------------------------------------------------------------- priority
def test_trains_on_the_map_are_served_before_trains_waiting_to_depart():
    # Train 1 enters the lower branch at step 1 ((2, 7) at 2, (2, 6) at 3). Train 0 is ready at step 3 at (1, 1). At
    # step 3 both ask for the stem from opposite ends: train 1 (on the map) is served first and gets it (its stretch:
    # through F and the whole stem), so train 0's dispatch is masked until train 1 arrives on (1, 0) at 3 + 7 = 10 and
    # has left (1, 1) at 9 (train 0 may follow onto its start cell). Train 0: dispatched at 9, on (1, 1) at 10, F at
    # 15, (0, 8) at 18. Served the other way round, train 0 would get the stem at step 3 and train 1 would wait at
    # (2, 6) until step 9 (arrivals 12 and 16).
    sim = shielded(rails.fork(6), [Train((1, 1), E, (0, 8), earliest_departure=3), Train((2, 7), W, (1, 0))])
    log = play(sim)
    assert log[:3] == [(1, [(1, "D", [1, 1])]), (2, [(1, "R", [1, 0, 1])]),
                       (3, [(0, "D", [0, 1]), (1, "R", [1, 0, 1])])]
    assert log[3:] == masked(0, "D", range(4, 9)) + [(9, [(0, "D", [1, 1])])] + [
        (13, [(0, "R", [1, 0, 1])]), (14, [(0, "R", [1, 0, 1])]), (15, [(0, "R", [1, 1, 1])])]
    assert outcome(sim) == ([18, 10], (2, 0, 6, 0))


def test_a_train_its_controller_will_not_move_is_served_last():
    # As above at step 3, but the controller says it moves only train 0 now (intent_source): train 1 is served after
    # train 0's dispatch, which gets the stem, and train 1 is masked at (2, 6).
    sim = shielded(rails.fork(6), [Train((1, 1), E, (0, 8), earliest_departure=3), Train((2, 7), W, (1, 0))])
    sim.step(eager(sim))
    sim.step(eager(sim))
    assert [(d.handle, d.mask.astype(int).tolist()) for d in sim.pending] == [(0, [0, 1]), (1, [1, 0, 1])]
    sim.shield.intent_source = lambda: {0}
    sim.refresh_masks()
    assert [(d.handle, d.mask.astype(int).tolist()) for d in sim.pending] == [(0, [1, 1]), (1, [0, 0, 1])]


def test_a_planner_that_tells_the_shield_its_branch_claims_no_track_with_the_other():
    # The case of test_both_options_allowed_at_a_decision_point_keep_out_a_train_against_either, played by the planner:
    # at step 3 train 0 stands at S and its plan takes the main line. Plain pp_decisions is allowed both branches there,
    # so the siding is claimed too and train 1's dispatch onto it is masked (the plan's move: one masked move); told
    # the plan binds, the shield allows train 0 only the main line, and train 1 departs at 3 and arrives a step sooner.
    def played(spec):
        sim = shielded(rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((0, 4), W, (0, 2), earliest_departure=3)])
        controller = make_controller(spec)
        controller.reset(sim)
        log = []
        while not sim.done:
            log.append((sim.elapsed_steps, [(d.handle, d.kind.name[0], d.mask.astype(int).tolist()) for d in sim.pending]))
            sim.step(controller.act(sim, sim.pending) if sim.pending else {})
        return log[2], [a.arrival_time for a in sim.env.agents], controller.masked_moves

    assert played("pp_decisions") == ((3, [(0, "R", [1, 1, 1]), (1, "D", [0, 1])]), [7, 7], 1)
    assert played("pp_decisions_told") == ((3, [(0, "R", [1, 0, 1]), (1, "D", [1, 1])]), [7, 6], 0)


def test_binding_routes_leave_a_train_without_one_both_branches():
    # Train 0 stands at S at step 2 (both branches free). Binding on, a route source that names the main line binds
    # it to the main line; one that names no route for it (a train the plan has given up) leaves it both branches.
    sim = shielded(rails.passing_loop(), [Train((1, 1), E, (1, 6))])
    sim.step(eager(sim))
    sim.step(eager(sim))
    assert [(d.handle, d.mask.astype(int).tolist()) for d in sim.pending] == [(0, [1, 1, 1])]
    s = int(sim.positions[0])
    main = [s + 4 * k for k in range(5)]  # S = (1, 2) east to (1, 6) along row 1
    sim.shield.binding = True
    for source, mask in ((lambda h, state: (main, main.index(state))), [1, 0, 1]), ((lambda h, state: None), [1, 1, 1]):
        sim.shield.route_source = source
        sim.refresh_masks()
        assert [(d.handle, d.mask.astype(int).tolist()) for d in sim.pending] == [(0, mask)]


# --------------------------------------------------------------- a train standing at a hold
def test_a_broken_down_train_at_a_hold_is_committed_only_to_the_edge_it_faces():
    # Train 0 enters the lower branch at step 1 and stands on its hold (2, 6) at step 3, where it is let go; it breaks
    # down in that step for 6 steps (steps 3-8 without moving), so it stands there with no pending decision while
    # train 1 is ready at step 5. Standing at a hold it is committed only to the edge (2, 6)-F, not to its stretch
    # along the stem: train 1 is dispatched at 5 and runs to its hold (1, 4) (on (1, 1) at 6, (1, 4) at 9). At 9
    # train 0 is repaired and asked again; now train 1 (committed to (1, 4)-(1, 5)) keeps it out until train 1 stands
    # on F at 11 leaving for the upper branch: train 1 arrives on (0, 8) at 14, train 0 enters F at 12 and arrives on
    # (1, 0) at 18. Were the broken-down train committed to its stretch, train 1 would wait until 15 (arrivals 16, 24).
    sim = shielded(rails.fork(6), [Train((2, 7), W, (1, 0)), Train((1, 1), E, (0, 8), earliest_departure=5)],
                   malfunctions={(4, 0): 6})
    assert play(sim) == [
        (1, [(0, "D", [1, 1])]), (2, [(0, "R", [1, 0, 1])]), (3, [(0, "R", [1, 0, 1])]),
        (5, [(1, "D", [1, 1])]),
        (9, [(0, "R", [0, 0, 1]), (1, "R", [1, 0, 1])]), (10, [(0, "R", [0, 0, 1]), (1, "R", [1, 0, 1])]),
        (11, [(0, "R", [1, 0, 1]), (1, "R", [1, 0, 1])]),
    ]
    assert outcome(sim) == ([18, 14], (2, 0, 2, 1))


def test_a_slow_train_passing_a_hold_is_committed_only_to_the_edge_it_faces():
    # Train 0 runs at half speed: on (2, 7) at steps 2-3 (asked at 3, at the cell's exit), on (2, 6) at 4-5. At step 4
    # it stands in the hold (2, 6) without a pending decision (it is asked at 5) when train 1 is ready: committed only to
    # the edge into F, so train 1 is dispatched at 4 and train 0 is held at 5. Train 1 then runs as in the test above
    # (on (1, 1) at 5, its hold (1, 4) at 8, F at 10 leaving north, (0, 8) at 13); train 0 enters F at 11 and takes two
    # steps per cell to (1, 0): 11 + 2 * 6 = 23. Committed to its stretch, it would keep train 1 out until step 16.
    sim = shielded(rails.fork(6), [Train((2, 7), W, (1, 0), speed=0.5), Train((1, 1), E, (0, 8), earliest_departure=4)])
    assert play(sim) == [
        (1, [(0, "D", [1, 1])]), (3, [(0, "R", [1, 0, 1])]), (4, [(1, "D", [1, 1])]),
        *masked(0, "R", (5, 6, 7)),
        (8, [(0, "R", [0, 0, 1]), (1, "R", [1, 0, 1])]), (9, [(0, "R", [0, 0, 1]), (1, "R", [1, 0, 1])]),
        (10, [(0, "R", [1, 0, 1]), (1, "R", [1, 0, 1])]),
    ]
    assert outcome(sim) == ([23, 13], (2, 0, 5, 0))


# ---------------------------------------------------------------------------- malfunctions
SINGLE = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]


def test_a_train_breaking_down_inside_a_single_track_keeps_it_until_it_has_left():
    # Train 0 is dispatched at 1 and committed to the whole track (no hold on it); it stands on (0, 3) at step 4 and
    # breaks down there for 4 steps (it stands there until step 8), then runs on: (0, 7) at 12, arrives on (0, 8) at
    # 13, four steps late. Train 1 is masked the whole time, the breakdown included, and leaves at 13: (0, 1) at
    # 13 + 1 + 7 = 21.
    sim = shielded(rails.single_track(), SINGLE, malfunctions={(5, 0): 4})
    log = play(sim)
    assert log[0] == (1, [(0, "D", [1, 1]), (1, "D", [0, 1])])
    assert log[1:] == masked(1, "D", range(2, 13)) + [(13, [(1, "D", [1, 1])])]
    assert outcome(sim) == ([13, 21], (2, 0, 12, 1))
    assert int(sim.deadlock_step.max()) == -1


def test_a_train_broken_down_off_the_map_holds_no_track():
    # Train 0 breaks down before it departs (steps 1-3 off the map, not asked): committed to nothing, so train 1 gets
    # the track at step 1 and arrives on (0, 1) at 9. Train 0 is asked from step 4 (repaired), masked while train 1 is
    # on the track, dispatched at 9 as train 1 arrives and leaves (0, 1) free: (0, 1) at 10, (0, 8) at 17.
    sim = shielded(rails.single_track(), SINGLE, malfunctions={(1, 0): 4})
    assert play(sim) == [(1, [(1, "D", [1, 1])])] + masked(0, "D", range(4, 9)) + [(9, [(0, "D", [1, 1])])]
    assert outcome(sim) == ([17, 9], (2, 0, 5, 1))


# -------------------------------------------------------------------------- fractional speeds
def test_a_half_speed_train_keeps_a_single_track_for_twice_as_long():
    # Train 0 at half speed: on (0, 1) at 2, two steps per cell, arrives on (0, 8) at 2 + 2 * 7 = 16. Train 1 waits
    # the whole time and arrives on (0, 1) at 16 + 1 + 7 = 24.
    sim = shielded(rails.single_track(), [Train((0, 1), E, (0, 8), speed=0.5), Train((0, 8), W, (0, 1))])
    log = play(sim)
    assert log[0] == (1, [(0, "D", [1, 1]), (1, "D", [0, 1])])
    assert log[1:] == masked(1, "D", range(2, 16)) + [(16, [(1, "D", [1, 1])])]
    assert outcome(sim) == ([16, 24], (2, 0, 15, 0))


def test_a_half_speed_train_on_the_stem_is_asked_at_cell_exits_only():
    # Train 0 (half speed) enters the stem at step 1 ((1, 1) at 2-3, then two steps per cell); train 1 enters the
    # lower branch (its start (2, 7) is a hold: asked at 2) and stands on (2, 6) at 3, masked while train 0's route
    # still runs along the stem to F. Train 0 is asked at its holds only at their exits: (1, 4) at 9, (1, 5) at 11;
    # it stands on F at 12-13, so from 12 nothing of its route is left against train 1's, but F is occupied: train 1,
    # let go at 12, cannot move, is asked again at 13 and enters F at 14 as train 0 leaves it. Arrivals: train 0 on
    # (0, 8) at 14 + 2 * 2 = 18, train 1 on (1, 0) at 14 + 6 = 20.
    sim = shielded(rails.fork(6), [Train((1, 1), E, (0, 8), speed=0.5), Train((2, 7), W, (1, 0))])
    both = lambda a, b: [(0, "R", a), (1, "R", b)]  # noqa: E731
    assert play(sim) == [
        (1, [(0, "D", [1, 1]), (1, "D", [1, 1])]), (2, [(1, "R", [1, 0, 1])]),
        *masked(1, "R", range(3, 9)), (9, both([1, 0, 1], [0, 0, 1])), *masked(1, "R", (10,)),
        (11, both([1, 0, 1], [0, 0, 1])), (12, [(1, "R", [1, 0, 1])]), (13, both([1, 0, 1], [1, 0, 1])),
    ]
    assert outcome(sim) == ([18, 20], (2, 0, 9, 0))


# ------------------------------------------------------------------------ two trains at one start
def test_two_trains_at_one_start_follow_each_other_and_the_oncoming_train_waits():
    # Trains 0 and 1 both start on (0, 1) for (0, 8); train 2 comes the other way. At step 1 both are allowed (they
    # follow each other), but only train 0 can enter the start cell: train 1 stands, is asked again at 2 and follows
    # ((0, 1) at 3, arrives at 10, one step behind train 0's 9). Train 2 is masked until both have arrived: 10 + 8 = 18.
    sim = shielded(rails.single_track(), [Train((0, 1), E, (0, 8)), Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))])
    log = play(sim)
    assert log[:2] == [(1, [(0, "D", [1, 1]), (1, "D", [1, 1]), (2, "D", [0, 1])]),
                       (2, [(1, "D", [1, 1]), (2, "D", [0, 1])])]
    assert log[2:] == masked(2, "D", range(3, 10)) + [(10, [(2, "D", [1, 1])])]
    assert outcome(sim) == ([9, 10, 18], (3, 0, 9, 0))


def test_an_oncoming_train_keeps_two_trains_at_one_start_out():
    # Train 0 gets the track at step 1 and arrives on (0, 1), the start of trains 1 and 2, at 9. Both are masked until
    # then; at 9 both are allowed and enter in handle order: train 1 on (0, 1) at 10 (arrives on (0, 8) at 17), train 2
    # at 11 (arrives on (0, 6) at 16).
    sim = shielded(rails.single_track(), [Train((0, 8), W, (0, 1)), Train((0, 1), E, (0, 8)), Train((0, 1), E, (0, 6))])
    assert play(sim) == [(1, [(0, "D", [1, 1]), (1, "D", [0, 1]), (2, "D", [0, 1])])] + [
        (t, [(1, "D", [0, 1]), (2, "D", [0, 1])]) for t in range(2, 9)] + [
        (9, [(1, "D", [1, 1]), (2, "D", [1, 1])]), (10, [(2, "D", [1, 1])])]
    assert outcome(sim) == ([9, 17, 16], (3, 0, 16, 0))


def test_two_trains_at_one_start_for_one_target_get_one_answer_while_the_oncoming_train_runs():
    # As above with one target for both: they ask the same question (one route), answered once per grant: masked at
    # 1-8 (train 2's answer is train 1's), both allowed at 9, when train 0 has arrived; train 1 enters first.
    sim = shielded(rails.single_track(), [Train((0, 8), W, (0, 1)), Train((0, 1), E, (0, 8)), Train((0, 1), E, (0, 8))])
    assert play(sim) == [(1, [(0, "D", [1, 1]), (1, "D", [0, 1]), (2, "D", [0, 1])])] + [
        (t, [(1, "D", [0, 1]), (2, "D", [0, 1])]) for t in range(2, 9)] + [
        (9, [(1, "D", [1, 1]), (2, "D", [1, 1])]), (10, [(2, "D", [1, 1])])]
    assert outcome(sim) == ([9, 17, 18], (3, 0, 16, 0))


def test_a_dispatch_at_a_hold_claims_only_the_edge_it_faces_and_answers_are_reused_only_until_the_next_grant():
    # All four ready at step 1. Train 0 ((1, 1) west, one cell to (1, 0)) is allowed first: a grant. Trains 1 and 3
    # stand at the hold (0, 6) for (1, 0): their route runs through F and the whole stem. Train 1 is allowed, and
    # committed only to the edge into F it faces at its start (it is asked again at (0, 6) before it moves on), so
    # train 2, dispatched at (1, 5) into the lower branch, is allowed too: its stretch runs against train 1's route
    # on the stem, not against that edge. Train 3 asks train 1's question after two more grants: asked afresh, it is
    # masked by train 2's claim on (1, 5) -> F. At step 2 train 1 is masked at (0, 6) until train 2 has passed F
    # (step 3); train 3 follows train 1 from (0, 6).
    sim = shielded(rails.fork(6), [Train((1, 1), W, (1, 0)), Train((0, 6), W, (1, 0)), Train((1, 5), E, (2, 8)),
                                   Train((0, 6), W, (1, 0))])
    assert play(sim) == [(1, [(0, "D", [1, 1]), (1, "D", [1, 1]), (2, "D", [1, 1]), (3, "D", [0, 1])]),
                         (2, [(1, "R", [0, 0, 1]), (2, "R", [1, 0, 1]), (3, "D", [0, 1])]),
                         (3, [(1, "R", [1, 0, 1]), (2, "R", [1, 0, 1]), (3, "D", [1, 1])]), (4, [(3, "R", [1, 0, 1])])]
    assert outcome(sim) == ([3, 10, 6, 11], (4, 0, 3, 0))


def test_two_trains_at_one_start_whose_route_turns_back_the_second_waits_for_the_first():
    # Both start on (1, 3) east for (1, 1): east to the dead end, turned, back west past their start. Train 1 would
    # follow train 0 in and meet it coming out, so it is masked (its stretch runs back over train 0's start edge)
    # until train 0 has come back past (1, 3) (step 10). Train 0 is never masked, also where it asks the question
    # that masked train 1 (its own commitment is left out of its answer); it arrives at 12, train 1 at 21.
    sim = shielded(rails.passing_loop(), [Train((1, 3), E, (1, 1)), Train((1, 3), E, (1, 1))])
    log = play(sim)
    assert log[0] == (1, [(0, "D", [1, 1]), (1, "D", [0, 1])])
    assert all(mask[0] == 1 for _, asked in log for h, _, mask in asked if h == 0)
    assert [t for t, asked in log if (1, "D", [0, 1]) in asked] == list(range(1, 10))
    assert outcome(sim) == ([12, 21], (2, 0, 9, 0))


# ----------------------------------------------------------------- both options of a decision point
def test_both_options_allowed_at_a_decision_point_keep_out_a_train_against_either():
    # Train 0 is asked at S at step 3 with nothing against it: Planned (the main line) and Deviate (the siding) are
    # both allowed, and both count as its commitments for the trains served after it. Train 1, ready at 3 on the
    # siding for its west end (0, 2), runs against the Deviate branch only: masked at 3. Train 0 takes the main line,
    # so at 4 train 1 is dispatched; both arrive at 7.
    sim = shielded(rails.passing_loop(), [Train((1, 1), E, (1, 6)), Train((0, 4), W, (0, 2), earliest_departure=3)])
    assert play(sim) == [(1, [(0, "D", [1, 1])]), (2, [(0, "R", [1, 0, 1])]),
                         (3, [(0, "R", [1, 1, 1]), (1, "D", [0, 1])]), (4, [(0, "R", [1, 0, 1]), (1, "D", [1, 1])]),
                         (5, [(0, "R", [1, 0, 1])]), (6, [(1, "R", [1, 0, 1])])]
    assert outcome(sim) == ([7, 7], (2, 0, 1, 0))


# --------------------------------------------------------------------------- a route back over itself
@pytest.mark.parametrize("rail, train, arrival", [
    (rails.passing_loop, Train((1, 3), E, (1, 1)), 12),  # east to the dead end, turned, back west past S
    (lambda: rails.fork(3), Train((1, 1), E, (1, 0)), 13),  # into a branch, turned at its dead end, back to the stem
])
def test_a_train_whose_route_turns_back_over_its_own_track_is_not_held_by_itself(rail, train, arrival):
    # Its route runs over the reverse of the edges it is committed to (a dead end turns it round): against its own
    # commitment, which never masks its own move. It is asked at each hold and never masked.
    sim = shielded(rail(), [train])
    log = play(sim)
    assert all(mask[0] == 1 for _, asked in log for _, _, mask in asked)
    assert outcome(sim) == ([arrival], (1, 0, 0, 0))


# ------------------------------------------------------------------------------------- ring
def test_opposing_trains_on_the_ring_one_waits_and_unshielded_they_deadlock():
    # The ring has no switch, so no decision on it. Train 0 runs clockwise (0, 1) -> (0, 2) -> (1, 2) -> (2, 2) -> (2, 1)
    # (on (0, 1) at 2, arrives at 6); train 1 runs counter-clockwise from (1, 2) over (0, 2), (0, 1) to (0, 0), against
    # it. Train 1 is masked while train 0's route still runs over its own (steps 1-3); at 4 train 0 stands on (1, 2)
    # leaving it southwards: train 1 is dispatched, follows onto its start cell at 5 and arrives at 8.
    trains = [Train((0, 1), E, (2, 1)), Train((1, 2), N, (0, 0))]
    sim = shielded(rails.ring(), trains)
    assert play(sim) == [(1, [(0, "D", [1, 1]), (1, "D", [0, 1])]), *masked(1, "D", (2, 3)), (4, [(1, "D", [1, 1])])]
    assert outcome(sim) == ([6, 8], (2, 0, 3, 0))
    bare = Simulator(build_env(rails.ring(), trains, 60))
    play(bare)  # both dispatched at 1: they meet head-on between (0, 2) and (1, 2) at step 3
    assert bare.metrics().n_deadlocked == 2 and int(bare.deadlock_step.min()) == 3


def test_trains_running_the_same_way_round_the_ring_are_never_held():
    sim = shielded(rails.ring(), [Train((0, 1), E, (2, 1)), Train((1, 2), S, (1, 0))])
    assert play(sim) == [(1, [(0, "D", [1, 1]), (1, "D", [1, 1])])]
    assert outcome(sim) == ([6, 6], (2, 0, 0, 0))


# -------------------------------------------------------------------------------- trap spur
def test_on_the_trap_spur_the_branch_that_cannot_reach_the_target_is_never_offered():
    # Train 0 runs east along the main line to (3, 6); at S = (3, 2) its other exit leads into the balloon, from which
    # (3, 6) cannot be reached, so it has no Deviate. Train 1 comes west from (3, 6) and waits until train 0 arrives at
    # 7; then it runs, is asked at its holds before S ((3, 4) at 10, (3, 3) at 11) and arrives on (3, 0) at 14.
    trains = [Train((3, 1), E, (3, 6)), Train((3, 6), W, (3, 0))]
    sim = shielded(rails.trap_spur(), trains)
    assert play(sim) == [
        (1, [(0, "D", [1, 1]), (1, "D", [0, 1])]), (2, [(0, "R", [1, 0, 1]), (1, "D", [0, 1])]),
        (3, [(0, "R", [1, 0, 1]), (1, "D", [0, 1])]), *masked(1, "D", (4, 5, 6)), (7, [(1, "D", [1, 1])]),
        (10, [(1, "R", [1, 0, 1])]), (11, [(1, "R", [1, 0, 1])]),
    ]
    assert outcome(sim) == ([7, 14], (2, 0, 6, 0))
    bare = Simulator(build_env(rails.trap_spur(), trains, 60))
    play(bare)
    assert bare.metrics().n_deadlocked == 2


@pytest.mark.parametrize("swap", [False, True], ids=["into the balloon first", "out of the balloon first"])
def test_on_the_trap_spur_branch_one_train_enters_the_balloon_the_other_leaves_it(swap):
    # One train runs from (3, 1) up the branch into the balloon (target (0, 3): S at 3, (2, 2) at 4, R = (1, 2) at 5,
    # (0, 2) at 6, arrives at 7); the other starts on R heading down the branch for (3, 0) ((2, 2), S, (3, 1), 4 cells).
    # The branch is single track: the lower handle is dispatched at 1, the other waits.
    into, out = Train((3, 1), E, (0, 3)), Train((1, 2), S, (3, 0))
    sim = shielded(rails.trap_spur(), [out, into] if swap else [into, out])
    if not swap:
        # Out of the balloon: dispatched at 5 as the first one leaves R, on R at 6, arrives at 6 + 4 = 10.
        assert play(sim) == [
            (1, [(0, "D", [1, 1]), (1, "D", [0, 1])]), (2, [(0, "R", [1, 0, 1]), (1, "D", [0, 1])]),
            (3, [(0, "R", [1, 1, 1]), (1, "D", [0, 1])]), (4, [(0, "R", [1, 0, 1]), (1, "D", [0, 1])]),
            (5, [(1, "D", [1, 1])]), (6, [(1, "R", [1, 0, 1])]), (7, [(1, "R", [1, 0, 1])]),
        ]
        assert outcome(sim) == ([7, 10], (2, 0, 4, 0))
    else:
        # Out first: on R at 2 (a decision point: down or round the balloon), arrives on (3, 0) at 6; the other is
        # dispatched at 5 as it leaves (3, 1), and arrives at 6 + 5 = 11.
        assert play(sim) == [
            (1, [(0, "D", [1, 1]), (1, "D", [0, 1])]), (2, [(0, "R", [1, 1, 1]), (1, "D", [0, 1])]),
            (3, [(0, "R", [1, 0, 1]), (1, "D", [0, 1])]), (4, [(1, "D", [0, 1])]), (5, [(1, "D", [1, 1])]),
            (6, [(1, "R", [1, 0, 1])]), (7, [(1, "R", [1, 1, 1])]), (8, [(1, "R", [1, 0, 1])]),
        ]
        assert outcome(sim) == ([6, 11], (2, 0, 4, 0))


# ----------------------------------------------------------------- random answers, all of the above
@pytest.mark.parametrize("rail, trains, malfunctions", [
    (rails.ring, [Train((0, 1), E, (2, 1)), Train((1, 2), N, (0, 0)), Train((2, 0), W, (0, 2))], None),
    (rails.trap_spur, [Train((3, 1), E, (0, 3)), Train((1, 2), S, (3, 0)), Train((3, 6), W, (3, 0)),
                       Train((3, 1), E, (3, 6))], None),
    (rails.trap_spur, [Train((3, 1), E, (0, 3)), Train((1, 2), S, (3, 0)), Train((3, 6), W, (3, 0))],
     {(3, 0): 3, (4, 2): 5, (6, 1): 4}),
    (lambda: rails.fork(4), [Train((1, 1), E, (0, 6), speed=0.5), Train((2, 5), W, (1, 0)),
                             Train((0, 5), W, (2, 6), speed=1 / 3)], None),
    (lambda: rails.fork(4), [Train((1, 1), E, (0, 6)), Train((1, 1), E, (2, 6)), Train((2, 5), W, (1, 0))],
     {(3, 0): 4, (5, 2): 3}),
    (rails.passing_loop, [Train((1, 1), E, (1, 6), speed=0.5), Train((1, 6), W, (1, 1)), Train((1, 6), W, (1, 0))],
     {(4, 1): 5}),
], ids=["ring", "trap spur", "trap spur, malfunctions", "fork, fractional speeds", "fork, two at one start, malfunctions",
        "passing loop, fractional speed, two at one start, malfunction"])
def test_random_answers_under_the_shield_never_deadlock(rail, trains, malfunctions):
    # Twenty seeds of uniformly random allowed answers; the same answers without the shield deadlock on some seeds.
    deadlocked_bare = 0
    for seed in range(20):
        for shield in (True, False):
            sim = Simulator(build_env(rail(), trains, 40, malfunctions=malfunctions), options=SimOptions(shield=shield))
            m = run_episode(RandomController(seed=seed), sim)
            assert m.n_arrived + m.n_cancelled + m.n_in_transit + m.n_deadlocked == m.n_trains
            if shield:
                assert m.n_deadlocked == 0, seed
            else:
                deadlocked_bare += m.n_deadlocked > 0
    assert deadlocked_bare > 0
