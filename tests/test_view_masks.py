"""Every view's ``action_masks()`` on hand-made rails, with and without the shield, derived from the rail.

The views build their simulator from a level; here ``make_env`` is pointed at a hand-made rail (a real Flatland
``RailEnv``, only its source swapped). Movement facts (shared/DESIGN.md): a train dispatched at step t stands on its
start cell at t + 1 and moves one cell per step.
"""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np
import pytest

from sb3_flatland.envs import DispatchView, MonolithicView, RoutingView
from sb3_flatland.envs import base as view_base
from sb3_flatland.envs.timestep import TimestepView
from sb3_flatland.sim.decisions import DecisionKind

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, W, Train, build_env  # noqa: E402

STANDOFF = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]  # the two ends of the single track
LOOP = [Train((1, 1), E, (0, 3)), Train((1, 6), W, (1, 1))]  # the passing loop: one turns into the siding


@pytest.fixture
def rail_of(monkeypatch):
    def use(rail, trains, steps=60):
        monkeypatch.setattr(view_base, "make_env", lambda level, seed: build_env(rail(), trains, steps))
    return use


def masks_by_step(view, answer, steps):
    """{(timestep, handle): mask} of the view's decisions up to ``steps``, answering ``answer(mask)``."""
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        view.reset(seed=0)
    while view.sim.elapsed_steps <= steps:
        d = view._queue[0]
        mask = view.action_masks()
        out[(view.sim.elapsed_steps, d.handle)] = mask.astype(int).tolist()
        _, _, done, _, _ = view.step(answer(mask))
        if done:
            break
    return out


@pytest.mark.parametrize("shield", [False, True])
def test_dispatch_view_on_the_single_track(rail_of, shield):
    # Both trains ask at step 1 ([Dispatch, Wait]). Unshielded both may go (and meet head-on); under the shield train 0
    # is served first and committed to the whole track, so train 1 may only wait until train 0 arrives at step 9.
    rail_of(rails.single_track, STANDOFF)
    masks = masks_by_step(DispatchView(level=0, shield=shield), lambda m: int(np.flatnonzero(m)[0]), 9)
    assert masks[(1, 0)] == [1, 1]
    if shield:
        assert [masks[(t, 1)] for t in range(1, 9)] == [[0, 1]] * 8
        assert masks[(9, 1)] == [1, 1]
    else:
        assert masks[(1, 1)] == [1, 1] and (2, 1) not in masks  # dispatched at once


@pytest.mark.parametrize("shield", [False, True])
def test_monolithic_view_on_the_single_track(rail_of, shield):
    # Flatland's actions [DO_NOTHING, LEFT, FORWARD, RIGHT, STOP] off the map: DO_NOTHING waits, FORWARD dispatches.
    rail_of(rails.single_track, STANDOFF)
    masks = masks_by_step(MonolithicView(level=0, shield=shield), lambda m: int(np.flatnonzero(m)[-1]), 1)
    assert masks[(1, 0)] == [1, 0, 1, 0, 0]
    assert masks[(1, 1)] == ([1, 0, 0, 0, 0] if shield else [1, 0, 1, 0, 0])


@pytest.mark.parametrize("shield", [False, True])
def test_timestep_view_on_the_single_track(rail_of, shield):
    # One step answers both trains; per slot [Dispatch, Wait, -]; slots without a decision allow only the placeholder.
    rail_of(rails.single_track, STANDOFF)
    view = TimestepView(level=0, shield=shield)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        view.reset(seed=0)
    masks = view.action_masks().reshape(-1, 3).astype(int).tolist()
    assert masks[0] == [1, 1, 0]
    assert masks[1] == ([0, 1, 0] if shield else [1, 1, 0])
    assert all(m == [1, 0, 0] for m in masks[2:])


@pytest.mark.parametrize("shield", [False, True])
def test_routing_view_on_the_passing_loop(rail_of, shield):
    # Greedy dispatches both at step 1. At step 3 train 0 stands at S = (1, 2) heading east, train 1 at M = (1, 5)
    # heading west: [Planned, Deviate, Stop] all allowed unshielded. Train 0's shortest route turns into the siding
    # (its target (0, 3) is there) and train 1's runs along the main line, so they pass; Deviate would send each onto
    # the other's track towards it, and the shield masks exactly that.
    rail_of(rails.passing_loop, LOOP, 40)
    masks = masks_by_step(RoutingView(level=0, shield=shield), lambda m: 0, 3)
    expected = [1, 0, 1] if shield else [1, 1, 1]
    assert masks[(3, 0)] == expected and masks[(3, 1)] == expected


@pytest.mark.parametrize("shield", [False, True])
def test_monolithic_view_on_the_passing_loop(rail_of, shield):
    # Flatland's actions [DO_NOTHING, LEFT, FORWARD, RIGHT, STOP] at step 3. Train 0 at S heading east: its planned
    # branch turns left into the siding (MOVE_LEFT), the other goes straight on the main line (MOVE_FORWARD). Train 1
    # at M heading west: planned straight on (MOVE_FORWARD), the other turns right into the siding (MOVE_RIGHT). The
    # shield masks each alternative (towards the other train); DO_NOTHING is never allowed at a switch.
    rail_of(rails.passing_loop, LOOP, 40)
    view = MonolithicView(level=0, shield=shield)
    planned = {0: 1, 1: 2}  # the planned branch's Flatland action per train (dispatch: MOVE_FORWARD)

    def answer(mask):
        d = view._queue[0]
        go = 2 if d.kind == DecisionKind.DISPATCH else planned[d.handle]
        return go if mask[go] else int(np.flatnonzero(mask)[0])

    masks = masks_by_step(view, answer, 3)
    assert masks[(3, 0)] == ([0, 1, 0, 0, 1] if shield else [0, 1, 1, 0, 1])
    assert masks[(3, 1)] == ([0, 0, 1, 0, 1] if shield else [0, 0, 1, 1, 1])


@pytest.mark.parametrize("shield", [False, True])
def test_dispatch_view_on_the_passing_loop(rail_of, shield):
    # At step 1 both trains may depart, with or without the shield: their routes part at the loop (train 0 takes
    # the siding), so they oppose only on (1, 1)-S, which train 0 is committed to but train 1's stretch (to M and
    # the cell beyond) does not reach: whoever gets to the loop first, they pass there.
    rail_of(rails.passing_loop, LOOP, 40)
    masks = masks_by_step(DispatchView(level=0, shield=shield), lambda m: 0, 1)
    assert masks[(1, 0)] == [1, 1] and masks[(1, 1)] == [1, 1]
