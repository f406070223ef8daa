"""The shield (sim/shield.py) on hand-made rails, with outcomes derived from the rail and Flatland's movement rules.

Movement facts used below (shared/DESIGN.md): a train dispatched at step t stands on its start cell at t + 1 and
moves one cell per step; a target cell is free again the step after an arrival; a train may enter a cell another
one leaves in the same step.
"""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np
import pytest

from sb3_flatland.controllers import RandomController
from sb3_flatland.registry import make_controller
from sb3_flatland.evaluation import evaluate_episode, make_simulator, run_episode
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.shield import Track, head_on
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.sim.options import SimOptions

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, W, Train, build_env  # noqa: E402

GO = {DecisionKind.DISPATCH: int(DispatchAction.DISPATCH), DecisionKind.ROUTING: int(RoutingAction.PLANNED)}


def eager(sim: Simulator) -> dict[int, int]:
    """Dispatch and follow the plan wherever the mask allows it, else hold (greedy under the shield)."""
    return {d.handle: d.or_hold(GO[d.kind]) for d in sim.pending}


def play(sim: Simulator, policy=eager) -> list[tuple[int, list]]:
    """Run to the end; return (timestep, [(handle, kind letter, mask)]) of every timestep with decisions."""
    log = []
    while not sim.done:
        log.append((sim.elapsed_steps, [(d.handle, d.kind.name[0], d.mask.astype(int).tolist()) for d in sim.pending]))
        sim.step(policy(sim))
    return log


def arrivals(sim: Simulator) -> list:
    return [a.arrival_time for a in sim.env.agents]


# ------------------------------------------------------------------------------------ routes
def test_route_stretch_runs_to_the_edge_out_of_the_first_hold():
    # Fork with a 6-cell stem: heading east, the holds are the last two stem cells (1, 4), (1, 5) and F = (1, 6) is a
    # decision point. From (1, 1) a move runs to (1, 4) and faces (1, 5) there: four edges.
    sim = Simulator(build_env(rails.fork(6), [Train((1, 1), E, (0, 8))], 30), options=SimOptions(shield=True))
    width = sim.graph.width
    n = sim.graph.height * width
    flat = lambda r, c: r * width + c  # noqa: E731
    route = sim.shield.route(0, int(sim.start_state[0]))
    cells = [(1, c) for c in range(1, 7)] + [(0, 6), (0, 7), (0, 8)]
    edges = tuple(flat(*a) * n + flat(*b) for a, b in zip(cells[:-1], cells[1:]))
    assert route.edges == edges
    assert route.stretch == edges[:4]
    assert route.standing == edges[:1]
    assert route.rev == tuple(flat(*b) * n + flat(*a) for a, b in zip(cells[:-1], cells[1:]))
    assert route.track.index == {e: i for i, e in enumerate(edges)}
    # Two cells on, the train's planned route is the same track's suffix, its stretch again up to (1, 4), facing (1, 5).
    next_state = int(sim.graph.successor[int(sim.start_state[0])].max())
    on = sim.shield.route(0, next_state)
    assert on.track is route.track and on.edges == edges[1:] and on.stretch == edges[1:4]


def test_route_without_a_hold_ahead_runs_to_the_end():
    r = Track([3, 4, 5, 6], [True, False, False, False], n_cells=10).route()
    assert r.stretch == r.edges == (34, 45, 56)
    assert Track([3], [True], n_cells=10).route().stretch == ()
    # From the last state before the target the stretch is the last edge.
    assert Track([3, 4, 5, 6], [True, True, True, False], n_cells=10).route(2).stretch == (56,)


def test_head_on_needs_the_stretch_and_the_commitment_on_one_opposing_run():
    # Cells are plain numbers (n_cells = 100). R runs 1..7; B runs 7, 6, then through a passing place 50 to 4, 3, 2, 1.
    # They oppose on two runs: R's edges 0-2 (1-2-3-4 against B's 4-3-2-1, B's edges 3-5) and R's edge 5 (6-7 against
    # B's 7-6, B's edge 0); on 4-5-6 against 6-50-4 they part, so there the two can pass.
    holds = [False] * 8
    r = Track([1, 2, 3, 4, 5, 6, 7], holds, 100).route()
    b = Track([7, 6, 50, 4, 3, 2, 1], holds, 100).route()
    assert head_on(r, 2, b, 1) is False  # R enters the western run, B is committed only in the eastern one
    assert head_on(r, 2, b, 3) is False  # B's commitment reaches the passing place, not the western run
    assert head_on(r, 2, b, 4) is True  # B committed to 4-3: the western run, which R's stretch enters
    assert head_on(r, 6, b, 1) is True  # R's stretch reaches 6-7, where B is committed
    assert head_on(r, 5, b, 1) is False  # ... but not if it stops at 6
    # B further on its track (a suffix route): standing on 2 facing 1, it meets R's first edge 1-2; from 4 on, once
    # it is committed to 4-3, the western run is reached by R's stretch of two edges.
    track = b.track
    assert head_on(r, 2, track.route(5), 1) is True
    assert head_on(r, 2, track.route(3), 1) is True
    assert head_on(r, 1, track.route(3), 1) is True  # 1-2 starts the run whose far end, 4-3, B is committed to
    assert head_on(Track([9, 8], holds, 100).route(), 1, track.route(3), 3) is False
    # One run the whole way: any stretch meets any commitment.
    assert head_on(Track([1, 2, 3, 4], holds, 100).route(), 1, Track([4, 3, 2, 1], holds, 100).route(), 1) is True
    # Following each other is never head-on.
    assert head_on(Track([1, 2, 3, 4], holds, 100).route(), 3, Track([2, 3, 4, 5], holds, 100).route(), 3) is False


# ------------------------------------------------------------------------- single track
def test_two_trains_at_both_ends_of_a_single_track_one_enters_the_other_waits():
    # No junction, so no hold: a dispatched train runs to its target without being asked again. Both are asked at
    # step 1; train 0 is served first and dispatched, train 1 waits while train 0 is committed to the track. Train 0
    # is on (0, 1) at step 2 and arrives on (0, 8) seven cells later, at step 9; train 1 is dispatched then and
    # arrives on (0, 1) at 9 + 1 + 7 = 17. Unshielded, both leave at step 1 and meet head-on.
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]
    sim = Simulator(build_env(rails.single_track(), trains, 60), options=SimOptions(shield=True))
    log = play(sim)
    assert log[0] == (1, [(0, "D", [1, 1]), (1, "D", [0, 1])])
    assert log[1:] == [(t, [(1, "D", [0, 1])]) for t in range(2, 9)] + [(9, [(1, "D", [1, 1])])]
    assert arrivals(sim) == [9, 17]
    m = sim.metrics()
    assert (m.n_arrived, m.n_deadlocked, m.n_shield_holds) == (2, 0, 8)

    bare = Simulator(build_env(rails.single_track(), trains, 60))
    play(bare)
    assert bare.metrics().n_deadlocked == 2


def test_same_timestep_tie_goes_to_the_lower_handle():
    # The same two trains with their handles swapped: now the train starting in the east is served first.
    trains = [Train((0, 8), W, (0, 1)), Train((0, 1), E, (0, 8))]
    sim = Simulator(build_env(rails.single_track(), trains, 60), options=SimOptions(shield=True))
    log = play(sim)
    assert log[0] == (1, [(0, "D", [1, 1]), (1, "D", [0, 1])])
    assert arrivals(sim) == [9, 17]


# ----------------------------------------------------------------------------------- fork
def test_a_train_in_a_single_track_keeps_a_train_out_at_the_far_end_until_it_has_left():
    # Train 0 runs east along the stem to the upper branch; train 1 comes from the lower branch and runs west into
    # the stem. Train 1 stands at its hold (2, 6) before F from step 3 (its start (2, 7) is a hold too: asked at 2,
    # runs one cell) and may not enter while train 0's route still runs through the stem towards F: masked at 3-6.
    # At step 7 train 0 stands on F, leaving it for the upper branch, so nothing of its route is left on train 1's:
    # train 1 enters F at step 8 as train 0 leaves it (following is allowed), and runs six cells to (1, 0): 14.
    # Train 0: on (1, 1) at 2, F at 7, (0, 8) at 10.
    trains = [Train((1, 1), E, (0, 8)), Train((2, 7), W, (1, 0))]
    sim = Simulator(build_env(rails.fork(6), trains, 60), options=SimOptions(shield=True))
    log = dict(play(sim))
    assert [log[t] for t in (3, 4)] == [[(1, "R", [0, 0, 1])]] * 2
    assert [log[t] for t in (5, 6)] == [[(0, "R", [1, 0, 1]), (1, "R", [0, 0, 1])]] * 2
    assert log[7] == [(0, "R", [1, 0, 1]), (1, "R", [1, 0, 1])]
    assert arrivals(sim) == [10, 14]
    assert sim.metrics().n_shield_holds == 4

    bare = Simulator(build_env(rails.fork(6), trains, 60))
    play(bare)
    assert bare.metrics().n_deadlocked == 2


def test_a_train_let_go_that_holds_yields_the_track_at_its_next_decision():
    # Train 0 (served first) holds while train 1 is on the map or still to depart; train 1 goes whenever allowed. At
    # step 1 train 0 is let go and holds, so at step 2 it is served after train 1, which gets the track: on (0, 8)
    # at 3, arrives on (0, 1) at 10. Train 0 is masked meanwhile and leaves at step 10: (0, 1) at 11, (0, 8) at 18.
    # Served in handle order every time instead, train 0 would keep the track it never takes, and train 1 wait for it.
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]
    sim = Simulator(build_env(rails.single_track(), trains, 60), options=SimOptions(shield=True))

    def polite(s):
        answers = eager(s)
        if 0 in answers and s.env.agents[1].arrival_time is None:
            answers[0] = int(DispatchAction.WAIT)
        return answers

    log = dict(play(sim, polite))
    assert log[1] == [(0, "D", [1, 1]), (1, "D", [0, 1])]
    assert log[2] == [(0, "D", [0, 1]), (1, "D", [1, 1])]
    assert arrivals(sim) == [18, 10]


# ---------------------------------------------------------------------------- passing loop
def test_on_a_passing_loop_both_trains_pass_without_waiting():
    # Train 0 turns into the siding at S (its target (0, 3) is there), train 1 runs west along the main line through
    # S after train 0 has left (1, 1)-S. Their routes share only the edge (1, 1)-S, and train 0 is past it before
    # train 1 gets there: nobody is held, and the episode is the unshielded one (arrivals 5 and 7). The shield masks
    # only the options that would have met: at step 3, Deviate of train 0 at S (the main line, towards train 1) and
    # of train 1 at M (the siding, towards train 0).
    trains = [Train((1, 1), E, (0, 3)), Train((1, 6), W, (1, 1))]
    shielded = Simulator(build_env(rails.passing_loop(), trains, 40), options=SimOptions(shield=True))
    bare = Simulator(build_env(rails.passing_loop(), trains, 40))
    log, bare_log = dict(play(shielded)), dict(play(bare))
    assert arrivals(shielded) == arrivals(bare) == [5, 7]
    assert bare_log[3] == [(0, "R", [1, 1, 1]), (1, "R", [1, 1, 1])]
    assert log[3] == [(0, "R", [1, 0, 1]), (1, "R", [1, 0, 1])]
    assert shielded.metrics().n_shield_holds == 0


@pytest.mark.parametrize("rail, trains", [
    (rails.passing_loop, [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1))]),
    (rails.single_track, [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1)), Train((0, 3), E, (0, 6))]),
    (lambda: rails.fork(4), [Train((1, 1), E, (0, 6)), Train((2, 5), W, (1, 0)), Train((0, 5), W, (2, 6))]),
])
def test_random_under_the_shield_never_deadlocks(rail, trains):
    # A hundred seeds of uniformly random allowed answers (Dispatch/Wait, Planned/Deviate/Stop).
    deadlocked_bare = 0
    for seed in range(100):
        for shield in (True, False):
            sim = Simulator(build_env(rail(), trains, 40), options=SimOptions(shield=shield))
            m = run_episode(RandomController(seed=seed), sim)
            if shield:
                assert m.n_deadlocked == 0, seed
            else:
                deadlocked_bare += m.n_deadlocked > 0
    assert deadlocked_bare > 0  # the same answers without the shield do deadlock


def answers_of(sim: Simulator, controller) -> list[tuple[int, dict]]:
    controller.reset(sim)
    out = []
    while not sim.done:
        answers = controller.act(sim, sim.pending) if sim.pending else {}
        out.append((sim.elapsed_steps, answers))
        sim.step(answers)
    return out


@pytest.mark.parametrize("spec", ["pp_decisions", "pp_decisions_told", "rescheduler"])
@pytest.mark.parametrize("rail, trains, expected", [
    # Opposing trains on the passing loop: the shortest routes both take the main line, the plan sends one through the
    # siding; the shield checks the plan's route and lets both pass.
    (rails.passing_loop, [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1))], [7, 9]),
    # One single track: the plan holds the westbound train off the map until the eastbound one has arrived.
    (rails.single_track, [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))], [9, 17]),
    (lambda: rails.fork(4), [Train((1, 1), E, (0, 6)), Train((2, 5), W, (1, 0))], [8, 10]),
])
def test_the_planners_plan_is_never_masked(rail, trains, expected, spec):
    # The shielded episode is the unshielded one, answer for answer, and every train arrives when planned.
    runs = [Simulator(build_env(rail(), trains, 40), options=SimOptions(shield=shield)) for shield in (True, False)]
    planners = [make_controller(spec) for _ in runs]
    shielded, bare = (answers_of(sim, planner) for sim, planner in zip(runs, planners))
    assert shielded == bare
    assert arrivals(runs[0]) == arrivals(runs[1]) == expected
    assert planners[0].masked_moves == 0 and runs[0].shield.route_source is not None


def test_the_shield_checks_the_route_its_source_gives():
    # On the passing loop, train 0 intends the siding: that route replaces its Deviate option at S, the shortest one
    # stays its Planned option, and a source that gives nothing leaves the shortest routes.
    trains = [Train((1, 1), E, (1, 6))]
    sim = Simulator(build_env(rails.passing_loop(), trains, 40), options=SimOptions(shield=True))
    shield, w = sim.shield, sim.graph.width
    at_s = (1 * w + 2) * 4 + E
    siding = [at_s, (0 * w + 2) * 4 + 0, (0 * w + 3) * 4 + E, (0 * w + 4) * 4 + E, (0 * w + 5) * 4 + 2,
              (1 * w + 5) * 4 + 3, (1 * w + 6) * 4 + E]
    shield.route_source = lambda h, s: (siding, 0) if s == at_s else None
    planned, deviate = shield._options(0, at_s, True)
    assert planned is shield.route(0, at_s)
    assert deviate is shield.intended(0, at_s)
    assert [e % shield.n_cells for e in deviate.edges] == [s >> 2 for s in siding[1:]]
    assert shield.intended(0, (1 * w + 1) * 4 + E) is None


# ------------------------------------------------------------------------------- invariants
def test_the_shield_only_narrows_masks_and_always_leaves_the_hold():
    # On a level-2 episode: every shielded mask is the unshielded one minus some moves; Wait / Stop always remain.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = make_simulator(make_controller("greedy"), 2, 3, options=SimOptions(shield=True))
    bare_masks = {0: [1, 1], 1: [1, 0, 1], 2: [1, 1, 1]}
    seen_masked = 0
    while not sim.done:
        for d in sim.pending:
            code = 0 if d.kind == DecisionKind.DISPATCH else 1 + int(sim.alt_next[sim.target_index[d.handle], sim.positions[d.handle]] >= 0)
            full = np.array(bare_masks[code], dtype=bool)
            assert not (d.mask & ~full).any()
            assert d.mask[-1] if d.kind == DecisionKind.ROUTING else d.mask[DispatchAction.WAIT]
            seen_masked += bool((full & ~d.mask).any())
        sim.step(eager(sim))
    assert seen_masked > 0


def test_snapshot_restore_replays_the_shielded_episode():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = make_simulator(make_controller("greedy"), 2, 1, options=SimOptions(shield=True))
    for _ in range(15):
        sim.step(eager(sim))
    snap = sim.snapshot()
    first = play(sim)
    m1 = sim.metrics()
    sim.restore(snap)
    assert play(sim) == first
    assert sim.metrics() == m1 and m1.n_shield_holds > 0


def test_shielded_records_are_named_and_flatland_level_controllers_refused():
    rec = evaluate_episode("greedy", 0, 0, SimOptions(shield=True))
    assert rec.controller == "greedy@shield"
    with pytest.raises(ValueError, match="shield"):
        evaluate_episode("dla", 0, 0, SimOptions(shield=True))


def test_a_train_the_plan_gave_up_follows_its_shortest_path_under_the_shield():
    # A train parked by the planner (no path left, holding its cell in the plan) answers Stop unshielded; under the
    # shield a move is safe whenever the shield allows it, so it follows its planned path instead of standing forever.
    trains = [Train((1, 1), E, (1, 6))]
    for shield, expected in ((True, RoutingAction.PLANNED), (False, RoutingAction.STOP)):
        sim = Simulator(build_env(rails.passing_loop(), trains, 40), options=SimOptions(shield=shield))
        c = make_controller("pp_decisions")
        c.reset(sim)
        sim.step(c.act(sim, sim.pending))  # dispatched: on (1, 1) at step 2, asked at S = (1, 2) next
        while not sim.pending:
            sim.step({})
        (d,) = sim.pending
        c.planner.flatland_actions(sim)  # synced to this timestep
        c.planner.parked[d.handle] = int(sim.positions[d.handle]) >> 2
        c.planner.schedule.paths[d.handle] = None
        c.planner._moves_to.pop(d.handle, None)  # what MCP answers for a train without a path
        assert c.planner.decision_action(sim, d) == int(expected)


def test_controllers_answer_the_hold_where_their_move_is_masked():
    # Greedy, conflict-aware and pp_decisions each finish the single-track standoff under the shield without
    # answering a masked action (the simulator would raise), and nobody deadlocks.
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]
    for name in ("greedy", "conflict_aware", "pp_decisions", "random"):
        sim = Simulator(build_env(rails.single_track(), trains, 60), options=SimOptions(shield=True))
        m = run_episode(make_controller(name), sim)
        assert m.n_deadlocked == 0 and m.n_arrived == 2, name
