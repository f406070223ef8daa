"""The space-time forecast (sb3_flatland/sim/forecast.py) on hand-made rails: exact projected times and features."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.forecast import CELL_FEATURES, SUMMARY_FEATURES, Forecast, ForecastError
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, W, Train, build_env  # noqa: E402

H = 32.0  # the default horizon, the normaliser of times


def _facing_on_single_track(malfunctions=None, steps: int = 3) -> Simulator:
    """Train 0 at the west end heading east to (0, 8), train 1 at the east end heading west to (0, 1), both
    dispatched at step 1 (on the map from step 2), then ``steps`` timesteps simulated (every step is asked)."""
    env = build_env(rails.single_track(10), [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))], 40,
                    malfunctions=malfunctions)
    sim = Simulator(env, skip_steps=False, options=SimOptions())
    for _ in range(steps):
        sim.step({d.handle: 0 for d in sim.pending})
    return sim


def test_projected_times_on_single_track():
    sim = _facing_on_single_track()
    assert sim.elapsed_steps == 3 and (sim.positions // 4).tolist() == [2, 7]
    f = Forecast(sim)
    # Train 1 stands on cell 7 now and runs west one cell a step: cell 5 from step 5 to 6, coming from 6, going to 4.
    assert f.occupancy(5) == [(0, 6, 7, 4, 6), (1, 5, 6, 6, 4)]
    assert f.occupancy(7) == [(0, 8, 9, 6, 8), (1, 3, 4, -1, 6)]


def test_option_features_of_a_train_met_head_on():
    sim = _facing_on_single_track()
    f = Forecast(sim)
    cells, first = f.option_cells(0, 0)
    assert cells == [3, 4, 5, 6, 7, 8] and first == 4
    x = f.option_features(0, 0)
    per_cell = x[: 3 * f.n_cells].reshape(f.n_cells, 3)
    # Train 1 enters cell 3 at step 7, cell 4 at 6, cell 5 at 5, cell 6 at 4 and stands on cell 7 now (step 3);
    # train 0 would enter them at 4, 5, ..., 8. Cell 8 is only on train 0's route (train 1 came from there): slack 1.
    np.testing.assert_allclose(per_cell[:6, 0], np.array([3, 1, -1, -3, -5, H]) / H)
    np.testing.assert_array_equal(per_cell[:6, 1], [1, 1, 1, 1, 1, 0])
    np.testing.assert_array_equal(per_cell[:6, 2], [0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(per_cell[6:], np.tile([1, 0, 0], (4, 1)))  # the route has 6 cells
    exists, first_head_on, n_trains = x[3 * f.n_cells:]
    # Cell 5 (index 2) is the first that train 1 reaches no later than train 0: they meet between cells 4 and 5.
    assert (exists, first_head_on, n_trains) == (1.0, pytest.approx(0.2), pytest.approx(0.1))


def test_forecast_after_a_malfunction_starts_when_it_ends():
    # Train 1 breaks down at step 3 for 5 steps: at step 4 it has 3 left, moves again from step 7 and stands on
    # its next cell at step 8; its current cell stays occupied from now.
    sim = _facing_on_single_track(malfunctions={(3, 1): 5}, steps=4)
    assert sim.malfunction_remaining().tolist() == [0, 3]
    assert (sim.positions // 4).tolist() == [3, 8]
    f = Forecast(sim)
    assert [(e, l) for h, e, l, _, _ in f.occupancy(7) if h == 1] == [(8, 9)]
    assert [(e, l) for h, e, l, _, _ in f.occupancy(8) if h == 1] == [(4, 8)]
    per_cell = f.option_features(0, 0)[: 3 * f.n_cells].reshape(f.n_cells, 3)
    np.testing.assert_allclose(per_cell[:5, 0], np.array([6, 4, 2, 0, -5]) / H)


def test_same_direction_train_ahead_is_not_opposite():
    # Two trains heading east on one line: the one behind sees the one ahead on its cells, running the same way.
    env = build_env(rails.single_track(10), [Train((0, 3), E, (0, 8)), Train((0, 1), E, (0, 8))], 40)
    sim = Simulator(env, skip_steps=False, options=SimOptions())
    sim.step({})
    sim.step({d.handle: 0 for d in sim.pending})
    assert sim.elapsed_steps == 2 and (sim.positions // 4).tolist() == [3, 1]
    x = Forecast(sim).option_features(1, 0)
    per_cell = x[:30].reshape(10, 3)
    assert per_cell[:6, 1].tolist() == [0] * 6  # never against us
    assert x[31] == 1.0  # no head-on meeting
    # Train 0 is on cell 3 now (step 2) and on cell 4 at 3; train 1 would enter cell 2 at 3, cell 3 at 4.
    np.testing.assert_allclose(per_cell[1:3, 0], np.array([-2, -2]) / H)


def test_passing_loop_alternative_option_and_dispatch_option():
    # At S heading east: the planned exit is the main line, the alternative the siding; a waiting train's
    # option 0 is its route from the start cell, entered in the next timestep, and it has no option 1.
    trains = [Train((1, 1), E, (1, 6)), Train((1, 6), W, (1, 1), earliest_departure=5)]
    sim = Simulator(build_env(rails.passing_loop(), trains, 30), skip_steps=False, options=SimOptions())
    for _ in range(3):  # train 0 dispatched at step 1, on (1, 1) at 2, on S at 3; train 1 waits
        sim.step({d.handle: 0 if d.handle == 0 else 1 for d in sim.pending})
    assert sim.elapsed_steps == 3 and (sim.positions // 4).tolist() == [1 * 8 + 2, -1]
    f = Forecast(sim)
    main, _ = f.option_cells(0, 0)
    siding, _ = f.option_cells(0, 1)
    assert main[:3] == [1 * 8 + 3, 1 * 8 + 4, 1 * 8 + 5]
    assert siding[:5] == [2, 3, 4, 5, 1 * 8 + 5]
    cells, first = f.option_cells(1, 0)
    assert cells[:2] == [1 * 8 + 6, 1 * 8 + 5] and first == sim.elapsed_steps + 1
    assert f.option_cells(1, 1) == ([], sim.elapsed_steps)
    assert not f.option_features(1, 1).any()  # a missing option is all zeros, `exists` 0 included
    routing = next(d for d in sim.pending if d.handle == 0)
    assert routing.kind == DecisionKind.ROUTING
    both = f.decision_features(routing)
    np.testing.assert_array_equal(both, np.concatenate([f.option_features(0, 0), f.option_features(0, 1)]))
    assert both[f.n_features - 3] == 1.0 and both[2 * f.n_features - 3] == 1.0  # both options exist


def test_features_shape_and_names():
    f = Forecast(_facing_on_single_track(), horizon=16, n_cells=4)
    assert f.n_features == 4 * len(CELL_FEATURES) + len(SUMMARY_FEATURES) == 15
    assert f.batch([]).shape == (0, 30)


@pytest.mark.parametrize("kwargs", [{"horizon": 0}, {"n_cells": 0}])
def test_bad_sizes_raise(kwargs):
    with pytest.raises(ForecastError, match="must be >= 1"):
        Forecast(_facing_on_single_track(), **kwargs)


@pytest.mark.parametrize("handle,option", [(2, 0), (-1, 0), (0, 2)])
def test_unknown_train_or_option_raises(handle, option):
    with pytest.raises(ForecastError, match="no option"):
        Forecast(_facing_on_single_track()).option_cells(handle, option)


def test_forecast_wait_of_a_train_waiting_for_an_oncoming_one_on_single_track():
    from sb3_flatland.planning.forecast_wait import ForecastWait

    # Train 1 runs west from (0, 8) to (0, 1); train 0 waits at (0, 1) to run east once it may (ED 4). At step 4
    # train 1 stands on cell 6 and is forecast on cell 1 at step 9, its target, held until 10: train 0 can enter
    # its start cell at 10 at the earliest, so it waits 5 steps, then runs 7 cells and arrives at 17 (T_max 40).
    env = build_env(rails.single_track(10), [Train((0, 1), E, (0, 8), earliest_departure=4), Train((0, 8), W, (0, 1))], 40)
    sim = Simulator(env, skip_steps=False, options=SimOptions())
    for _ in range(4):
        sim.step({d.handle: 0 if d.handle == 1 else 1 for d in sim.pending})
    assert sim.elapsed_steps == 4 and (sim.positions // 4).tolist() == [-1, 6]
    fw = ForecastWait(sim)
    p = fw.path(0)
    assert p.from_off_map and [s >> 2 for s in p.states] == list(range(1, 9)) and p.times == list(range(10, 18))
    np.testing.assert_allclose(fw.features(0), [5 / 32, 1.0, 23 / 40], rtol=1e-6)
    np.testing.assert_allclose(fw.features(1), [0.0, 1.0, 31 / 40], rtol=1e-6)  # nobody in its way


@pytest.mark.parametrize("shield", [False, True])
def test_forecast_rule_releases_a_train_once_the_oncoming_one_has_passed(shield):
    from flatland.envs.step_utils.states import TrainState

    from sb3_flatland.controllers.forecast_rule import ForecastRuleController
    from sb3_flatland.evaluation import run_episode
    from sb3_flatland.registry import make_controller

    # Single track, train 0 east from (0, 1) (ready at 1), train 1 west from (0, 8) (ready at 2). Greedy sends both
    # in and they meet head-on; the rule releases train 1 only when its path around train 0's forecast enters the
    # map: train 0 arrives at (0, 8) at step 9 and holds it until 10, train 1 enters at 10 and arrives at 17.
    def episode(controller):
        env = build_env(rails.single_track(10), [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1), earliest_departure=2)], 40)
        sim = Simulator(env, options=SimOptions(shield=shield))
        return env, run_episode(controller, sim)

    env, m = episode(ForecastRuleController())
    assert m.success_rate == 1.0 and m.n_deadlocked == 0
    assert [a.state for a in env.agents] == [TrainState.DONE] * 2
    assert [a.arrival_time for a in env.agents] == [9, 17]
    if not shield:
        _, greedy = episode(make_controller("greedy"))
        assert greedy.success_rate == 0.0 and greedy.n_deadlocked == 2
