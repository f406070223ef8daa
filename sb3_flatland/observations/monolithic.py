"""Monolithic-view observation: a train's depth-2 tree features plus its Flatland state.

float32 ``[60]``: the 53 features of :mod:`sb3_flatland.observations.mapf` describing the train's
own depth-2 tree (computed from its start state while it is off the map), followed by a one-hot of
its Flatland ``TrainState`` (7 values: WAITING, READY_TO_DEPART, MALFUNCTION_OFF_MAP, MOVING,
STOPPED, MALFUNCTION, DONE). Off-map and on-map decisions share one policy, as in the paper's
monolithic baseline; the state one-hot is what lets it tell them apart.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from sb3_flatland.observations.mapf import N_FEATURES

N_STATES = 7
N_MONOLITHIC = N_FEATURES + N_STATES


def monolithic_space(tree_space: gym.spaces.Box) -> gym.spaces.Box:
    """The monolithic observation space, given the MAPF builder's (3, 53) space."""
    low = np.concatenate([tree_space.low[0], np.zeros(N_STATES, dtype=np.float32)]).astype(np.float32)
    high = np.concatenate([tree_space.high[0], np.ones(N_STATES, dtype=np.float32)]).astype(np.float32)
    return gym.spaces.Box(low=low, high=high, dtype=np.float32)


def monolithic_vectors(tree_vectors: np.ndarray, train_states: np.ndarray) -> np.ndarray:
    """float32 ``[m, 60]`` from tree vectors ``[m, 53]`` and TrainState values ``[m]``."""
    one_hot = np.zeros((tree_vectors.shape[0], N_STATES), dtype=np.float32)
    one_hot[np.arange(tree_vectors.shape[0]), np.asarray(train_states, dtype=np.int64)] = 1.0
    return np.concatenate([tree_vectors.astype(np.float32), one_hot], axis=1)
