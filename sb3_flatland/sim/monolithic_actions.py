"""Flatland's five actions as one action space for every decision (the monolithic baseline).

Off the map: MOVE_FORWARD dispatches, DO_NOTHING waits; the rest is masked (STOP_MOVING would put a
train that broke down off the map onto it). On the map at a decision point: the LEFT/FORWARD/RIGHT
that takes the planned branch, the one that takes the alternative branch (if it reaches the target),
and STOP_MOVING; DO_NOTHING is masked (it means "keep going straight", which at a switch is ambiguous).
Each allowed Flatland action maps onto exactly one decision-level action, so the simulator stays the
single place where actions are translated.
"""

from __future__ import annotations

import numpy as np
from flatland.envs.rail_env_action import RailEnvActions

from sb3_flatland.errors import InvalidActionError
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

N_FLATLAND_ACTIONS = 5
_NOOP, _LEFT, _FORWARD, _RIGHT, _STOP = (a.value for a in (
    RailEnvActions.DO_NOTHING, RailEnvActions.MOVE_LEFT, RailEnvActions.MOVE_FORWARD, RailEnvActions.MOVE_RIGHT, RailEnvActions.STOP_MOVING))


def _exit_actions(sim: Simulator, handle: int) -> tuple[int, int]:
    """(Flatland action of the planned exit, of the alternative exit or -1)."""
    s = int(sim.positions[handle])
    planned, alt = sim.next_states(handle)
    act = sim.graph.exit_action[s]
    pa = int(act[planned % 4]) if planned >= 0 else _FORWARD
    aa = int(act[alt % 4]) if alt >= 0 else -1
    return pa, aa


def flatland_mask(sim: Simulator, decision: Decision) -> np.ndarray:
    """bool ``[5]``: the Flatland actions allowed for ``decision``."""
    mask = np.zeros(N_FLATLAND_ACTIONS, dtype=bool)
    if decision.kind == DecisionKind.DISPATCH:
        mask[_NOOP] = bool(decision.mask[DispatchAction.WAIT])
        mask[_FORWARD] = bool(decision.mask[DispatchAction.DISPATCH])
        return mask
    pa, aa = _exit_actions(sim, decision.handle)
    mask[pa] = bool(decision.mask[RoutingAction.PLANNED])
    if aa >= 0 and decision.mask[RoutingAction.DEVIATE]:
        mask[aa] = True
    mask[_STOP] = bool(decision.mask[RoutingAction.STOP])
    return mask


def to_decision_action(sim: Simulator, decision: Decision, action: int) -> int:
    """The decision-level action that a Flatland ``action`` means for ``decision``.

    :raises InvalidActionError: if ``action`` is masked (see :func:`flatland_mask`).
    """
    mask = flatland_mask(sim, decision)
    action = int(action)
    if not (0 <= action < N_FLATLAND_ACTIONS and mask[action]):
        raise InvalidActionError(f"train {decision.handle}: Flatland action {action!r} is not allowed; mask={mask.astype(int).tolist()}")
    if decision.kind == DecisionKind.DISPATCH:
        return int(DispatchAction.DISPATCH if action == _FORWARD else DispatchAction.WAIT)
    if action == _STOP:
        return int(RoutingAction.STOP)
    pa, _ = _exit_actions(sim, decision.handle)
    return int(RoutingAction.PLANNED if action == pa else RoutingAction.DEVIATE)
