"""The MADS (dispatching) observation: exact values on a hand-made head-on scenario, and the batched build
against the per-path conflicts of :class:`Reservations` on a generated level."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_flatland.registry import make_controller
from sb3_flatland.observations.mads import MadsObservation
from sb3_flatland.sim.conflicts import Reservations, candidate_paths
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.simulator import Simulator
from rails import E, W, Train, build_env, single_track

HEAD_ON = [
    Train(start=(0, 1), heading=E, target=(0, 8), earliest_departure=1, latest_arrival=30),
    Train(start=(0, 8), heading=W, target=(0, 1), earliest_departure=3, latest_arrival=30),
]


def test_head_on_values_on_a_single_track():
    sim = Simulator(build_env(single_track(10), HEAD_ON, 40))
    while not any(d.handle == 1 for d in sim.pending):
        sim.step({d.handle: 0 for d in sim.pending})
    now, remaining_a = sim.elapsed_steps, len(sim.planned_path(0))
    obs = MadsObservation(n_slots=4, k=2).build(sim, 1)
    # B's only path runs 8 cells, (0, 8) -> (0, 1), travel time 1 + 7; A is on the map.
    np.testing.assert_allclose(obs["global"], [0.02, 0.5, 0.2, (40 - now) / 40, (40 - now - 8) / 40], rtol=1e-6)
    np.testing.assert_array_equal(obs["active_mask"], [1, 0, 0, 0])
    # Slot 0 (train A), path 0: shared from B's first cell, A's remaining cells, meeting head-on.
    np.testing.assert_allclose(obs["conflicts"][0, 0], [0.0, remaining_a / 8, 1.0])
    # Path 1 is the next loop-free state path: past the target to the dead end, then back onto the target
    # facing east (10 states); it shares the same 7 cells with A's path, as head-on.
    assert len(candidate_paths(sim, 1, 2)[1]) == 10 and remaining_a == 7
    np.testing.assert_allclose(obs["conflicts"][0, 1], [0.0, 7 / 10, 1.0], rtol=1e-6)
    # Empty slots: no conflict (dist 1).
    np.testing.assert_array_equal(obs["conflicts"][1:], np.tile([1.0, 0.0, 0.0], (3, 2, 1)))
    assert {k: v.dtype for k, v in obs.items()} == {k: np.float32 for k in obs}


def _by_hand(sim: Simulator, handle: int, n_slots: int, k: int) -> np.ndarray:
    """The conflicts array of one waiting train, one candidate path and one conflict at a time."""
    active = np.flatnonzero(sim.positions >= 0).tolist()
    feats = {h: [[1.0, 0.0, 0.0] for _ in range(k)] for h in active}
    reservations = Reservations(sim)
    for j, path in enumerate(candidate_paths(sim, handle, k)):
        length = max(len(path), 1)
        for c in reservations.conflicts(path, offset=1, exclude=handle):
            feats[c.other][j] = [c.dist_conflict / length, min(c.n_conflict_cells / length, 1.0), float(c.opposing and c.time_overlap)]
    # More active trains than slots: keep those meeting a candidate path soonest (ties by handle), in handle order.
    soonest = sorted(active, key=lambda h: (min(f[0] for f in feats[h]), active.index(h)))
    kept = sorted(soonest[:n_slots], key=active.index)
    out = np.tile(np.float32([1.0, 0.0, 0.0]), (n_slots, k, 1))
    for s, h in enumerate(kept):
        out[s] = np.float32(feats[h])
    return out


@pytest.mark.parametrize("n_slots", [80, 6])
def test_the_batch_equals_each_trains_conflicts_built_one_by_one(n_slots):
    sim = Simulator.from_level(2, 4)
    controller = make_controller("conflict_aware")
    controller.reset(sim)
    builder = MadsObservation(n_slots=n_slots, k=2)
    n_checked = n_overflow = 0
    while not sim.done and n_checked < 60:
        waiting = [d.handle for d in sim.pending if d.kind == DecisionKind.DISPATCH]
        if waiting:
            obs = builder.build_many(sim, waiting)
            assert obs["conflicts"].shape == (len(waiting), n_slots, 2, 3)
            for i, h in enumerate(waiting):
                np.testing.assert_allclose(obs["conflicts"][i], _by_hand(sim, h, n_slots, 2), rtol=1e-6)
            n_checked += len(waiting)
            n_overflow += int((sim.positions >= 0).sum() > n_slots)
        sim.step(controller.act(sim, sim.pending))
    assert n_checked >= 20
    assert (n_overflow > 0) == (n_slots < 80)
