"""Tests that kill the mutants of sim/metrics.py, sim/deadlocks.py and sim/shield.py that the other fast tests let
survive (make mutation; results/mutation.md lists them): exact values of the metrics, the deadlock finder on
hand-written wait graphs, and the shield on the hand-made rails of tests/rails.py."""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest

from sb3_flatland.sim.deadlocks import deadlocked_among, find_deadlocked
from sb3_flatland.sim.metrics import EpisodeMetrics, compute_metrics

sys.path.insert(0, os.path.dirname(__file__))


# ------------------------------------------------------------------------------------------------ metrics
def _five() -> EpisodeMetrics:
    """Five trains: 0 arrived 3 steps late, 1 arrived 2 early (no delay), 2 deadlocked, 3 never departed, 4 still on
    the map; 0 is also flagged deadlocked (an arrived train is never counted deadlocked)."""
    return compute_metrics(
        arrival_time=np.array([13, 8, -1, -1, -1]), latest_arrival=np.array([10, 10, 10, 10, 10]),
        deadlocked=np.array([True, False, True, False, False]), departed=np.array([True, True, True, False, True]),
        max_episode_steps=20, elapsed_steps=17, total_reward=-30.0, n_decisions=7, n_malfunctions=2, n_shield_holds=4)


def test_compute_metrics_exact_values():
    m = _five()
    assert (m.n_trains, m.max_episode_steps, m.elapsed_steps) == (5, 20, 17)
    assert (m.n_arrived, m.n_deadlocked, m.n_cancelled, m.n_in_transit) == (2, 1, 1, 1)
    assert m.arrival_delay == 1.5  # mean of 3 and max(0, -2) = 0
    assert (m.total_reward, m.normalized_reward) == (-30.0, 1.0 - 30.0 / 100)
    assert (m.n_decisions, m.n_malfunctions, m.n_shield_holds) == (7, 2, 4)
    assert (m.success_rate, m.deadlock_rate, m.cancelled_rate, m.stuck_rate) == (0.4, 0.2, 0.2, 0.2)


def test_as_dict_holds_every_field_and_the_four_rates():
    d = _five().as_dict()
    assert list(d) == EpisodeMetrics.field_names()
    assert {k: d[k] for k in ("success_rate", "deadlock_rate", "cancelled_rate", "stuck_rate")} == \
        {"success_rate": 0.4, "deadlock_rate": 0.2, "cancelled_rate": 0.2, "stuck_rate": 0.2}
    assert d["n_shield_holds"] == 4 and d["arrival_delay"] == 1.5


def test_no_arrival_no_delay_and_defaults():
    m = compute_metrics(arrival_time=np.array([-1, -1]), latest_arrival=np.array([5, 5]),
                        deadlocked=np.array([False, False]), departed=np.array([False, False]), max_episode_steps=10,
                        elapsed_steps=10, total_reward=0.0, n_decisions=0, n_malfunctions=0)
    assert math.isnan(m.arrival_delay)
    assert (m.n_cancelled, m.n_in_transit, m.n_shield_holds, m.normalized_reward) == (2, 0, 0, 1.0)
    assert EpisodeMetrics(2, 10, 10, 0, 0, 2, 0, math.nan, 0.0, 1.0, 0, 0).n_shield_holds == 0


# ---------------------------------------------------------------------------------------------- deadlocks
@pytest.mark.parametrize("waits, known, dead", [
    ({0: [1], 1: [0]}, (), {0, 1}),  # head-on pair
    ({0: [1], 1: [0], 2: [1]}, (), {0, 1, 2}),  # and a train queued behind it
    ({0: [1], 1: [0, 2], 2: [1]}, (), {0, 1, 2}),  # a tree of head-on pairs (0-1-2): no cycle of three
    ({0: [1, 3], 1: [0], 2: [3], 3: [2, 0]}, (), {0, 1, 2, 3}),  # a path of four trains, pairs head-on
    ({0: [1], 1: [2], 2: [0]}, (), set()),  # a cycle of three advances together
    ({0: [1], 1: [2], 2: [0], 3: [0]}, (), set()),  # and the train waiting on it may move after it
    ({0: [1], 1: [2], 2: [3], 3: [0]}, (), set()),  # a cycle of four
    ({0: [1, 2], 1: [0, 2], 2: [0, 1]}, (), set()),  # a triangle of head-on pairs holds a cycle of three
    ({0: [1], 1: [0], 2: [3], 3: [4], 4: [2]}, (), {0, 1}),  # a pair beside a cycle of three
    ({0: [1], 1: [5]}, (), set()),  # 5 can move (not examined, not known)
    ({0: [1], 1: [5]}, (5,), {0, 1}),  # 5 is known deadlocked
    ({0: [1], 1: [0], 2: [1, 7]}, (), {0, 1}),  # 2 has a way out past 7
    ({3: [2], 2: [1], 1: [0], 0: [9]}, (), set()),  # a queue behind a moving train, dropped link by link
])
def test_deadlocked_among(waits, known, dead):
    assert deadlocked_among(waits, frozenset(known)) == dead


def test_find_deadlocked_reads_the_occupants_of_every_next_cell():
    occupant = np.array([0, 1, -1, 2, 3])  # trains 0-3 in cells 0, 1, 3, 4; cell 2 free
    # 0 and 1 face each other; 2 waits on 1 and on the free cell 2; 3 has no next cell (not examined)
    assert find_deadlocked(occupant, [[1], [0], [1, 2], []], [0, 1, 2, 3]) == [0, 1]
    assert find_deadlocked(occupant, [[1], [0], [1], []], [2, 1, 0, 3]) == [2, 1, 0]  # in the order of handles
    assert find_deadlocked(occupant, [[1], [4]], [0, 1], known=(3,)) == [0, 1]
    assert find_deadlocked(occupant, [[1], [4]], [0, 1]) == []


# ------------------------------------------------------------------------------------------------- head_on
def _line(cells: list[int], holds: list[bool] | None = None) -> "Track":
    from sb3_flatland.sim.shield import Track

    return Track(cells, holds or [False] * len(cells), n_cells=10)


def test_head_on_walks_the_whole_run_to_the_oncoming_trains_commitment():
    """Cells 0-5 of one line: the mover runs east from 0, the other west from 5. Its first edge opposes the other's
    first edge only through the whole run of five edges, walked one edge at a time on both routes."""
    from sb3_flatland.sim.shield import head_on

    east, west = _line([0, 1, 2, 3, 4, 5]).route(), _line([5, 4, 3, 2, 1, 0]).route()
    assert head_on(east, 1, west, 1) and head_on(west, 1, east, 1)
    # The run ends where the routes part: west of 3 the other train runs on to 9, away from the mover's line.
    assert not head_on(east, 1, _line([5, 4, 3, 8, 9]).route(), 2)
    # From 2 the mover's first edge (2 -> 3) is not on the run (3-5); its second is.
    north = _line([5, 4, 3, 8, 9]).route()
    assert not head_on(_line([2, 3, 4, 5]).route(), 1, north, 1) and head_on(_line([2, 3, 4, 5]).route(), 2, north, 1)


def test_head_on_with_no_committed_edge_is_never_met():
    """A commitment of no edges opposes nothing, also where the other route's passed edges would continue the run."""
    from sb3_flatland.sim.shield import head_on

    east, west = _line([0, 1, 2, 3, 4, 5]).route(), _line([5, 4, 3, 2, 1, 0])
    assert not head_on(east, 5, west.route(1), 0) and head_on(east, 5, west.route(1), 1)
    assert not head_on(east, 5, west.route(0), 0)


# -------------------------------------------------------------------------------------------- decision sets
@pytest.mark.parametrize("name", ["decision_points", "signals", "single_signals"])
def test_decision_states_are_cached_per_graph_and_read_only(name):
    """The simulator and the shield index the decision set of a graph by reference: one array per (graph, set), which
    nobody can change."""
    from rails import Train, build_env, passing_loop, E

    from sb3_flatland.sim.decision_sets import decision_states
    from sb3_flatland.sim.simulator import Simulator

    sim = Simulator(build_env(passing_loop(), [Train((1, 1), E, (1, 6))], 30))
    states = decision_states(sim.graph, name)
    assert decision_states(sim.graph, name) is states and states.dtype == bool
    with pytest.raises(ValueError):
        states[0] = not states[0]


# ------------------------------------------------------------------------------- the shield against its rule
def _rule(shield, positions, asked, declined) -> list[tuple[bool, bool]]:
    """The rule of sim/shield.py's docstring checked train by train, as plainly as it reads: every train on the map
    committed to its stretch (only the edge it faces where it stands at a hold or is asked now); the pending moves
    in priority order, each masked when it meets the commitment of any other train head-on; a granted move the
    mover's commitment from then on (a dispatch at a hold: the edge out of its start); what the controller tells
    the shield (the trains it moves now, served first; intended routes that bind). No index of routes by edge,
    no memo, no set of committed edges: what the shield's own bookkeeping must not change."""
    from sb3_flatland.sim.shield import head_on

    is_hold, start = shield._is_hold, shield.sim._start_list
    now = {h for h, _, _ in asked}
    if shield.intent_source is not None:  # the trains the controller will not move go last
        moving = shield.intent_source()
        declined = set(declined) | {h for h in now if h not in moving}
    commits = {}
    for h, s in enumerate(positions):
        if s >= 0:
            r = shield.intended(h, s) or shield.route(h, s)
            commits[h] = [(r, len(r.standing) if (is_hold[s] or h in now) else len(r.stretch))]
    out: list = [None] * len(asked)
    for i in sorted(range(len(asked)), key=lambda i: (asked[i][0] in declined, asked[i][1], asked[i][0])):
        h, dispatch, has_alt = asked[i]
        s = start[h] if dispatch else positions[h]
        options = shield._options(h, s, has_alt)
        ok = [not any(head_on(r, len(r.stretch), theirs, k) for b, mine in commits.items() if b != h
                      for theirs, k in mine) for r in options]
        intended = shield.intended(h, s)
        if shield.binding and len(options) > 1 and intended in options:  # only the intended branch, where it binds
            ok = [good and r is intended for r, good in zip(options, ok)]
        out[i] = (ok[0], len(ok) > 1 and ok[1])
        granted = [r for r, good in zip(options, ok) if good]
        if granted:
            commits[h] = [(r, len(r.standing) if dispatch and is_hold[s] else len(r.stretch)) for r in granted]
    return out


@pytest.mark.parametrize("spec", ["random", "pp_decisions", "pp_decisions_told"])
def test_the_shields_answers_are_its_rule_checked_train_by_train(spec):
    """On random rails dense with trains (malfunctions, fractional speeds; the planner's intended routes for
    pp_decisions, and what it tells the shield for pp_decisions_told), every answer of the shield equals the rule checked train by train (:func:`_rule`, asked of a fresh
    shield each time, so no memory carries over): its index, memos and sets of committed edges change no answer."""
    import warnings

    from sb3_flatland.evaluation import run_episode
    from sb3_flatland.levels import Level, make_env
    from sb3_flatland.registry import make_controller
    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.sim.shield import Shield
    from sb3_flatland.sim.simulator import Simulator

    level = Level(n_trains=20, width=30, height=30, n_cities=3, malfunction_interval=40, malfunction_duration=(3, 8),
                  max_rails_between_cities=1, max_rail_pairs_in_city=1, speed_profile="fractional")
    calls, masked = 0, 0
    for seed in range(2):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the sparse generator warns when it places fewer cities than asked
            sim = Simulator(make_env(level, seed), options=SimOptions(shield=True))
        shield, allowed = sim.shield, sim.shield.allowed

        def checked(positions, asked, declined=()):
            nonlocal calls, masked
            fresh = Shield(sim)
            fresh.route_source, fresh.intent_source, fresh.binding = shield.route_source, shield.intent_source, \
                shield.binding
            want = _rule(fresh, positions, asked, declined)
            got = allowed(positions, asked, declined)
            assert [(bool(a), bool(b)) for a, b in got] == want, (sim.elapsed_steps, asked)
            calls, masked = calls + 1, masked + sum(not a for a, _ in want)
            return got

        shield.allowed = checked
        run_episode(make_controller(spec), sim)
    assert calls > 300 and masked > 300  # the rule was asked often, and masked often


def test_routes_are_kept_as_objects():
    """The shield's memos key routes by ``id``: a route asked again is the same object (a new one could reuse the id
    of a freed one and inherit its answers)."""
    from rails import Train, build_env, passing_loop, E

    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.sim.simulator import Simulator

    sim = Simulator(build_env(passing_loop(), [Train((1, 1), E, (1, 6))], 30), options=SimOptions(shield=True))
    shield, s = sim.shield, (1 * 8 + 2) * 4 + E  # at S, heading east: a decision point with the siding as Deviate
    assert shield.route(0, s) is shield.route(0, s) and shield.deviation(0, s) is shield.deviation(0, s)
    assert shield.deviation(0, s).edges[0] != shield.route(0, s).edges[0]
    states = [s, s + 4, s + 8]
    shield.route_source = lambda h, state: (states, states.index(state))
    assert shield.intended(0, s) is shield.intended(0, s) and shield.intended(0, s + 4) is shield.intended(0, s + 4)


def test_the_index_keeps_the_edges_a_looping_route_runs_over_again():
    """A route that runs over an edge twice (a controller's intended route round a loop) keeps that edge in the index
    of routes by edge after passing it once: the train runs over it again, and a train against it must find it."""
    from rails import Train, build_env, passing_loop, E

    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.sim.shield import Track
    from sb3_flatland.sim.simulator import Simulator

    shield = Simulator(build_env(passing_loop(), [Train((1, 1), E, (1, 6))], 30), options=SimOptions(shield=True)).shield
    # Cells 1 -> 2 -> 3 -> 4 -> 1 -> 2 -> 3 -> 5: edges 1->2 and 2->3 twice (twice exactly), 3->4, 4->1 and 3->5 once.
    track = Track([1, 2, 3, 4, 1, 2, 3, 5], [False] * 8, n_cells=10)
    assert track.repeated == {12, 23}
    assert Track([1, 2, 3], [False] * 3, n_cells=10).repeated == frozenset()
    assert Track([1, 2, 1, 2, 1, 2], [False] * 6, n_cells=10).repeated == {12, 21}  # 1->2 three times, 2->1 twice

    def indexed() -> set[int]:
        return {e for e, on in shield._owners.items() if 7 in on}

    shield._follow({7: [(track.route(0), 1)]})
    assert indexed() == set(track.edges)
    shield._follow({7: [(track.route(3), 1)]})  # on past 1->2 and 2->3 (the first time) and 3->4 ... 4->1 is next
    assert indexed() == set(track.edges[3:]) == {41, 12, 23, 35}
    shield._follow({7: [(track.route(6), 1)]})
    assert indexed() >= {35}


# --------------------------------------------------------------------------------- the simulator's mask code
@pytest.mark.parametrize("entry, answer, code", [
    ((0, True, False), (True, False), 0), ((0, True, False), (False, False), 3),  # Dispatch / Wait only
    ((0, False, False), (True, False), 1), ((0, False, False), (False, False), 4),  # Planned / Stop only
    ((0, False, True), (True, True), 2), ((0, False, True), (True, False), 1),  # both branches / Planned
    ((0, False, True), (False, True), 5), ((0, False, True), (False, False), 4),  # Deviate / Stop only
])
def test_the_shields_answer_becomes_the_decisions_code(entry, answer, code):
    """Codes of the pending decisions: 0 Dispatch/Wait, 1 Planned/Stop, 2 Planned/Deviate/Stop; the shield's masks
    3 (Wait only), 4 (Stop only), 5 (Deviate/Stop): each answer of the shield to each kind of decision."""
    from rails import Train, build_env, passing_loop, E

    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.sim.simulator import Simulator, _base_codes

    sim = Simulator(build_env(passing_loop(), [Train((1, 1), E, (1, 6))], 30), options=SimOptions(shield=True))
    sim.shield.allowed = lambda positions, asked, declined=(): [answer]
    assert sim._shielded_codes(_base_codes([entry]), [entry], [-1], set()) == [code]


@pytest.mark.parametrize("shield", [True, False])
def test_refresh_masks_with_nothing_changed_keeps_every_pending_decision(shield):
    """Three trains on one line, two of them pending (the third departs later): asking the shield again changes
    no mask, and the answers are checked against them as before (a masked Dispatch is refused, the others go);
    without a shield it does nothing."""
    from rails import Train, build_env, single_track, E, W

    from sb3_flatland.errors import InvalidActionError
    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.sim.simulator import Simulator

    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1)), Train((0, 4), E, (0, 5), earliest_departure=30)]
    sim = Simulator(build_env(single_track(), trains, 60), options=SimOptions(shield=shield))
    before = [(d.handle, d.mask.tolist()) for d in sim.pending]
    assert before == [(0, [True, True]), (1, [not shield, True])]
    sim.refresh_masks()
    assert [(d.handle, d.mask.tolist()) for d in sim.pending] == before
    if shield:
        with pytest.raises(InvalidActionError, match="masked"):
            sim.step({0: 0, 1: 0})
    sim.step({0: 0, 1: 1})  # train 0 dispatched, train 1 waits: train 0 stands on its start cell, train 1 off the map
    assert sim.positions[0] == ((0 * 10 + 1) * 4 + E) and sim.positions[1] == -1


def test_release_forgets_all_a_controller_told_the_shield():
    """Handing over (take-over), the shield forgets the routes, movers and binding it was told, and says whether it
    had been told anything."""
    from rails import Train, build_env, passing_loop, E

    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.sim.simulator import Simulator

    shield = Simulator(build_env(passing_loop(), [Train((1, 1), E, (1, 6))], 30), options=SimOptions(shield=True)).shield
    assert shield.release() is False
    for told in ({"route_source": lambda h, s: None}, {"intent_source": lambda: {0}}, {"binding": True}):
        for k, v in told.items():
            setattr(shield, k, v)
        assert shield.release() is True
        assert (shield.route_source, shield.intent_source, shield.binding) == (None, None, False)
    assert shield.release() is False
