"""Monolithic observation: layout, and the Flatland action of each branch on hand-made rails."""

from __future__ import annotations

import os
import sys

import numpy as np

from sb3_flatland.observations.builders import MonolithicObservation
from sb3_flatland.observations.monolithic import N_MONOLITHIC
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.monolithic_actions import flatland_mask, to_decision_action
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.sim.options import SimOptions

#: These tests describe the paper's decision set (branch choices only); holding decisions: tests/test_decision_sets.py.
PAPER = "decision_points"

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, Train, build_env  # noqa: E402

PLANNED_TURN, ALT_TURN, STATE = slice(60, 63), slice(63, 66), slice(53, 60)


def first_routing_decision(rail, train: Train):
    """Dispatch the single train and advance to its first routing decision: (sim, decision, obs [66])."""
    sim = Simulator(build_env(rail, [train], 40), options=SimOptions(PAPER))
    obs = MonolithicObservation(sim)
    (d,) = sim.pending
    assert d.kind == DecisionKind.DISPATCH
    off_map = obs.batch([d])[0]
    sim.step({d.handle: int(DispatchAction.DISPATCH)})
    while sim.pending[0].kind != DecisionKind.ROUTING:
        sim.step({p.handle: int(DispatchAction.DISPATCH) for p in sim.pending})
    (d,) = sim.pending
    return sim, d, off_map, obs.batch([d])[0]


def test_branch_actions_on_the_passing_loop():
    # At S heading east: the main line (FORWARD) is planned, the siding (LEFT) the alternative.
    sim, d, off_map, on_map = first_routing_decision(rails.passing_loop(), Train((1, 1), E, (1, 6)))
    assert off_map.shape == on_map.shape == (N_MONOLITHIC,) == (66,) and on_map.dtype == np.float32
    assert off_map[60:].tolist() == [0.0] * 6  # off the map MOVE_FORWARD dispatches: no branch actions
    assert sim.positions[d.handle] == sim.graph.state_id(((1, 2), E))
    assert on_map[PLANNED_TURN].tolist() == [0.0, 1.0, 0.0]
    assert on_map[ALT_TURN].tolist() == [1.0, 0.0, 0.0]
    assert on_map[STATE].sum() == 1.0
    # ... and they are the actions the mask allows and the view translates to Planned / Deviate.
    mask = flatland_mask(sim, d)
    planned = 1 + int(np.argmax(on_map[PLANNED_TURN]))
    alt = 1 + int(np.argmax(on_map[ALT_TURN]))
    assert mask[planned] and mask[alt]
    assert to_decision_action(sim, d, planned) == RoutingAction.PLANNED
    assert to_decision_action(sim, d, alt) == RoutingAction.DEVIATE


def test_branch_actions_at_the_fork_follow_the_target():
    for target, planned in (((0, 4), [1.0, 0.0, 0.0]), ((2, 4), [0.0, 0.0, 1.0])):
        sim, d, _, on_map = first_routing_decision(rails.fork(), Train((1, 1), E, target))
        assert sim.positions[d.handle] == sim.graph.state_id(((1, 2), E))
        assert on_map[PLANNED_TURN].tolist() == planned
        # The other branch is the alternative only if the target can be reached through it.
        alt_next = sim.alt_next[sim.target_index[d.handle], sim.positions[d.handle]]
        assert on_map[ALT_TURN].sum() == (1.0 if alt_next >= 0 else 0.0)
