"""Controllers on hand-made rails: greedy, conflict-aware dispatcher, composition, Deadlock Avoidance."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_flatland.controllers import (
    ConflictAwareDispatcher, DeadlockAvoidanceController, GreedyDispatcher, GreedyRouter, HierarchicalController, RandomController,
)
from sb3_flatland.registry import make_controller
from sb3_flatland.errors import InvalidActionError, UnknownNameError
from sb3_flatland.evaluation import make_simulator, run_episode
from sb3_flatland.sim.conflicts import Reservations, candidate_paths
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator
from rails import E, W, Train, build_env, single_track

# Two trains meeting on one track: A leaves first eastwards, B is ready at step 3 from the far end.
HEAD_ON = [
    Train(start=(0, 1), heading=E, target=(0, 8), earliest_departure=1, latest_arrival=30),
    Train(start=(0, 8), heading=W, target=(0, 1), earliest_departure=3, latest_arrival=30),
]


def _play(controller, trains=HEAD_ON, t_max=40):
    sim = Simulator(build_env(single_track(10), trains, t_max))
    metrics = run_episode(controller, sim)
    return sim, metrics


def test_greedy_dispatches_into_a_head_on_deadlock():
    sim, m = _play(make_controller("greedy"))
    assert m.n_arrived == 0 and m.n_deadlocked == 2
    assert (sim.deadlock_step >= 0).all()


def test_conflict_aware_holds_the_oncoming_train_until_the_track_is_clear():
    sim, m = _play(make_controller("conflict_aware"))
    assert m.n_arrived == 2 and m.n_deadlocked == 0
    dep = sim.departure_step
    # A enters at step 2; B waits until A has passed its start (A arrives at (0, 8) at step 2 + 7 = 9).
    assert dep[0] == 2
    assert dep[1] >= 9


def test_reservations_report_the_opposing_overlap():
    env = build_env(single_track(10), HEAD_ON, 40)
    sim = Simulator(env)
    while not any(d.handle == 1 for d in sim.pending):
        sim.step({d.handle: 0 for d in sim.pending})
    res = Reservations(sim)
    path = candidate_paths(sim, 1, k=2)[0]
    (conflict,) = res.conflicts(path, offset=1)
    assert conflict.other == 0 and conflict.opposing and conflict.time_overlap
    # B's path (0,8) -> (0,1): the first shared cell is B's start cell; A's remaining path covers 6 cells of it.
    assert conflict.dist_conflict == 0
    assert conflict.n_conflict_cells == len(sim.planned_path(0))


def _conflicts_by_hand(parts, path, offset, margin, exclude):
    """What :meth:`Reservations.conflict_arrays` must return, one loop at a time: matches ordered by path index,
    then by reservation order; per train its first and last match."""
    visits = [(int(c) // 4, h, o + j) for states, h, o in parts for j, c in enumerate(states)]
    matches = [(i, h, t) for i, s in enumerate(path) for c, h, t in visits if c == s // 4 and h != exclude]
    rows = {}
    for i, h, t in matches:
        rows.setdefault(h, []).append((i, t))
    out = []
    for h, ms in rows.items():  # dict order: the order the path meets the trains
        (i0, t0), (i1, t1) = ms[0], ms[-1]
        overlap = offset + i0 <= max(t0, t1) + margin and min(t0, t1) <= offset + i1 + margin
        out.append((h, i0, len(ms), len(ms) > 1 and t1 < t0, overlap))
    return out


def test_reservation_conflicts_match_a_loop_over_every_visit():
    sim = Simulator(build_env(single_track(10), HEAD_ON, 40))
    rng = np.random.default_rng(3)
    paths, settings = [], []
    for _ in range(200):
        res, parts = Reservations(sim, handles=[]), []
        for h in rng.choice(8, size=rng.integers(0, 6), replace=False):
            states = rng.integers(0, 40, size=rng.integers(1, 9))  # state ids of 10 cells: repeats and loops
            offset = int(rng.integers(0, 3))
            res.add(int(h), states, offset)
            parts.append((states, int(h), offset))
        path = rng.integers(0, 40, size=rng.integers(1, 9))
        offset, margin, exclude = int(rng.integers(0, 3)), int(rng.integers(0, 2)), int(rng.integers(-1, 8))
        got = list(zip(*(a.tolist() for a in res.conflict_arrays(path, offset, margin, exclude))))
        assert got == _conflicts_by_hand(parts, path, offset, margin, exclude)
        paths.append(path)
        settings.append((parts, offset, margin))
        if len(paths) == 4:  # four candidate paths at once, against the reservations of the last
            want = [any(opp and ov for *_, opp, ov in _conflicts_by_hand(parts, p, offset, margin, -1)) for p in paths]
            assert res.head_on(paths, offset, margin).tolist() == want
            paths, settings = [], []


def test_reservations_of_the_on_map_trains_are_their_planned_paths():
    """Reservations(sim) reads the simulator's cached planned cells: the same index as adding every on-map train's
    planned path by hand, at every timestep of a level-2 episode."""
    sim = make_simulator(make_controller("conflict_aware"), 2, 3)
    controller = make_controller("conflict_aware")
    controller.reset(sim)
    n_checked = 0
    while not sim.done:
        onmap = np.flatnonzero(sim.positions >= 0).tolist()
        by_hand = Reservations(sim, handles=[])
        for h in onmap:
            by_hand.add(h, sim.planned_path(h), 0)
        for got, want in zip(Reservations(sim)._index(), by_hand._index()):
            np.testing.assert_array_equal(got, want)
        for h, cells in zip(onmap, sim.planned_cells(onmap)):
            assert not cells.flags.writeable and cells.tolist() == [s // 4 for s in sim.planned_path(h)]
        n_checked += len(onmap)
        sim.step(controller.act(sim, sim.pending))
    assert n_checked > 100


def _gate_by_hand(rule, sim, wanted):
    """The conflict-aware rule one train and one path at a time, through :meth:`Reservations.conflicts`."""
    reservations, out = Reservations(sim), {}
    for h in sorted(wanted):
        if wanted[h] != int(DispatchAction.DISPATCH):
            out[h] = wanted[h]
            continue
        paths = candidate_paths(sim, h, rule.k)
        blocked = [any(c.opposing and c.time_overlap for c in reservations.conflicts(p, 1, rule.margin)) for p in paths]
        if all(blocked) if rule.require_all else any(blocked):
            out[h] = int(DispatchAction.WAIT)
        else:
            out[h] = int(DispatchAction.DISPATCH)
            reservations.add(h, paths[0], offset=1)
    return out


def test_the_batched_conflict_aware_rule_answers_as_one_train_at_a_time():
    from sb3_flatland.levels import make_env

    rules = [ConflictAwareDispatcher(), ConflictAwareDispatcher(margin=2), ConflictAwareDispatcher(require_all=True)]
    sim = Simulator(make_env(2, 0))
    driver, rng, checked, held = make_controller("greedy"), np.random.default_rng(0), 0, 0
    driver.reset(sim)
    while not sim.done:
        waiting = sorted(d.handle for d in sim.pending if d.kind == DecisionKind.DISPATCH)
        if waiting:
            wanted = {h: int(rng.integers(0, 2)) for h in waiting}
            for rule in rules:
                want = _gate_by_hand(rule, sim, wanted)
                hits = rule.map_hits(sim, waiting)  # as the guard shares them between its mask and its gate
                assert rule.gate(sim, wanted) == want == rule.gate(sim, wanted, hits)
                alone = [_gate_by_hand(rule, sim, {h: int(DispatchAction.DISPATCH)})[h] for h in waiting]
                assert rule.allowed(sim, waiting) == [a == int(DispatchAction.DISPATCH) for a in alone] == rule.allowed(sim, waiting, hits)
                held += sum(a != want[h] for h, a in wanted.items())
            checked += 1
        sim.step(driver.act(sim, sim.pending))
    assert checked >= 10 and held > 0  # the rule held trains back at some of the timesteps compared


def test_hierarchical_routes_each_kind_to_its_controller():
    seen = {}

    class Spy(GreedyRouter):
        def act(self, sim, decisions):
            seen.setdefault("route", set()).update(d.kind for d in decisions)
            return super().act(sim, decisions)

    class SpyD(GreedyDispatcher):
        def act(self, sim, decisions):
            seen.setdefault("dispatch", set()).update(d.kind for d in decisions)
            return super().act(sim, decisions)

    c = HierarchicalController(SpyD(), Spy())
    sim = Simulator.from_level(0, 0)
    run_episode(c, sim)
    assert seen["dispatch"] == {DecisionKind.DISPATCH}
    assert seen["route"] == {DecisionKind.ROUTING}
    with pytest.raises(TypeError, match="cannot answer routing"):
        HierarchicalController(GreedyDispatcher(), GreedyDispatcher())


def test_random_controller_only_picks_allowed_actions():
    sim = Simulator.from_level(1, 0)
    c = RandomController(seed=3)
    kinds = set()
    while not sim.done:
        acts = c.act(sim, sim.pending)
        for d in sim.pending:
            assert d.mask[acts[d.handle]]
            kinds.add(d.kind)
        sim.step(acts)
    assert kinds == {DecisionKind.DISPATCH, DecisionKind.ROUTING}


def test_dla_is_a_fresh_policy_per_episode_and_avoids_the_head_on_deadlock():
    dla = DeadlockAvoidanceController()
    _, m1 = _play(dla)
    first_policy = dla.policy
    _, m2 = _play(dla)
    assert dla.policy is not first_policy
    assert m1 == m2
    assert m1.n_deadlocked == 0 and m1.n_arrived == 2
    with pytest.raises(InvalidActionError):
        dla.act(None, [])


def test_make_controller_unknown_name():
    with pytest.raises(UnknownNameError, match="unknown controller 'x'"):
        make_controller("x")


def test_conflict_aware_rejects_bad_parameters():
    with pytest.raises(ValueError, match="k=0"):
        ConflictAwareDispatcher(k=0)
    with pytest.raises(ValueError, match="margin=-1"):
        ConflictAwareDispatcher(margin=-1)


def test_action_enums_are_the_documented_values():
    assert (DispatchAction.DISPATCH, DispatchAction.WAIT) == (0, 1)
    assert (RoutingAction.PLANNED, RoutingAction.DEVIATE, RoutingAction.STOP) == (0, 1, 2)
    assert np.array_equal(make_simulator(make_controller("greedy"), 0, 0).pending[0].mask, [True, True])


def test_matches_of_several_paths_are_each_paths_conflicts_with_its_own_exclusion():
    sim = Simulator(build_env(single_track(10), HEAD_ON, 40))
    rng = np.random.default_rng(5)
    for _ in range(100):
        res, parts = Reservations(sim, handles=[]), []
        for h in rng.choice(8, size=rng.integers(0, 6), replace=False):
            states = rng.integers(0, 40, size=rng.integers(1, 9))
            offset = int(rng.integers(0, 3))
            res.add(int(h), states, offset)
            parts.append((states, int(h), offset))
        paths = [rng.integers(0, 40, size=rng.integers(0, 9)) for _ in range(int(rng.integers(1, 5)))]
        excludes = rng.integers(-1, 8, size=len(paths)).tolist()
        offset, margin = int(rng.integers(0, 3)), int(rng.integers(0, 2))
        pid, *fields = res.matches(paths, offset, margin, excludes)
        got = list(zip(pid.tolist(), *(a.tolist() for a in fields)))
        want = [(p, *row) for p, path in enumerate(paths) for row in _conflicts_by_hand(parts, path, offset, margin, excludes[p])]
        assert got == want
