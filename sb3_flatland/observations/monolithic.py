"""Monolithic-view observation: a train's depth-2 tree features, its Flatland state and the Flatland
action that takes each of its two branches.

float32 ``[66]``:

- 0-52: the 53 features of :mod:`sb3_flatland.observations.mapf` describing the train's own depth-2
  tree (computed from its start state while it is off the map);
- 53-59: one-hot of its Flatland ``TrainState`` (7 values: WAITING, READY_TO_DEPART,
  MALFUNCTION_OFF_MAP, MOVING, STOPPED, MALFUNCTION, DONE);
- 60-62: one-hot (MOVE_LEFT, MOVE_FORWARD, MOVE_RIGHT) of the action that takes the planned branch;
- 63-65: the same for the alternative branch (all zero where there is none).

Off-map and on-map decisions share one policy, as in the paper's monolithic baseline; the state
one-hot is what lets it tell them apart. The tree describes branches as planned / alternative while
the policy answers in Flatland's LEFT / FORWARD / RIGHT, so the branch actions (zeros off the map,
where MOVE_FORWARD dispatches) are what let it act on what it sees: without them a policy cannot
tell which action follows its path.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from sb3_flatland.observations.mapf import N_FEATURES

N_STATES = 7
#: One-hot width of a branch's Flatland action (MOVE_LEFT, MOVE_FORWARD, MOVE_RIGHT = 1, 2, 3).
N_TURNS = 3
N_MONOLITHIC = N_FEATURES + N_STATES + 2 * N_TURNS


def monolithic_space(tree_space: gym.spaces.Box) -> gym.spaces.Box:
    """The monolithic observation space, given the MAPF builder's (3, 53) space."""
    n_flags = N_STATES + 2 * N_TURNS
    low = np.concatenate([tree_space.low[0], np.zeros(n_flags, dtype=np.float32)]).astype(np.float32)
    high = np.concatenate([tree_space.high[0], np.ones(n_flags, dtype=np.float32)]).astype(np.float32)
    return gym.spaces.Box(low=low, high=high, dtype=np.float32)


def _turn_one_hot(actions: np.ndarray) -> np.ndarray:
    """float32 ``[m, 3]``: one-hot of MOVE_LEFT/FORWARD/RIGHT (values 1-3); other values give zeros."""
    actions = np.asarray(actions, dtype=np.int64)
    out = np.zeros((actions.shape[0], N_TURNS), dtype=np.float32)
    ok = (actions >= 1) & (actions <= N_TURNS)
    out[np.flatnonzero(ok), actions[ok] - 1] = 1.0
    return out


def monolithic_vectors(
    tree_vectors: np.ndarray, train_states: np.ndarray, planned_actions: np.ndarray, alt_actions: np.ndarray
) -> np.ndarray:
    """float32 ``[m, 66]`` from tree vectors ``[m, 53]``, TrainState values ``[m]`` and the Flatland
    actions ``[m]`` of the planned and alternative branches (-1 where none)."""
    one_hot = np.zeros((tree_vectors.shape[0], N_STATES), dtype=np.float32)
    one_hot[np.arange(tree_vectors.shape[0]), np.asarray(train_states, dtype=np.int64)] = 1.0
    return np.concatenate(
        [tree_vectors.astype(np.float32), one_hot, _turn_one_hot(planned_actions), _turn_one_hot(alt_actions)], axis=1
    )
