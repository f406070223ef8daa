"""Controllers on hand-made rails: greedy, conflict-aware dispatcher, composition, Deadlock Avoidance."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_flatland.controllers import (
    ConflictAwareDispatcher,
    DeadlockAvoidanceController,
    GreedyDispatcher,
    GreedyRouter,
    HierarchicalController,
    RandomController,
    make_controller,
)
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
