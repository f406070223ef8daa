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


def exit_actions(sim: Simulator, handles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flatland actions of the planned and the alternative exit of each train's current state.

    :param handles: int ``[m]`` train handles.
    :return: two int64 ``[m]`` arrays: the LEFT/FORWARD/RIGHT value that takes the planned exit
        (FORWARD where there is no planned successor, -1 off the map) and the one that takes the
        alternative exit (-1 where there is none or the train is off the map).
    """
    handles = np.asarray(handles, dtype=np.int64)
    pos = sim.positions[handles].astype(np.int64)
    on = pos >= 0
    planned = np.full(handles.shape, -1, dtype=np.int64)
    alt = np.full(handles.shape, -1, dtype=np.int64)
    t = sim.target_index[handles[on]]
    planned[on] = sim.planned_next[t, pos[on]]
    alt[on] = sim.alt_next[t, pos[on]]
    act = sim.graph.exit_action
    s = np.maximum(pos, 0)
    pa = np.where(planned >= 0, act[s, np.maximum(planned, 0) % 4], _FORWARD).astype(np.int64)
    aa = np.where(alt >= 0, act[s, np.maximum(alt, 0) % 4], -1).astype(np.int64)
    return np.where(on, pa, -1), np.where(on, aa, -1)


def _exit_actions(sim: Simulator, handle: int) -> tuple[int, int]:
    """(Flatland action of the planned exit, of the alternative exit or -1) of one on-map train."""
    pa, aa = exit_actions(sim, np.array([handle]))
    return int(pa[0]), int(aa[0])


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
