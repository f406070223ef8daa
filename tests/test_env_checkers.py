"""The registered views pass SB3's and Gymnasium's env checkers (real simulator, level 0).

Both checkers step with random actions that ignore the masks, so the views are made with
``masked_action="default"``; a seed list exercises ``reset(seed=...)`` determinism. Every warning
is an error except the checkers' advice on the observation layouts, which are fixed by design.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_flatland  # noqa: F401  (registers the env ids)

ENV_IDS = ["sb3_flatland/Dispatch-v0", "sb3_flatland/Routing-v0", "sb3_flatland/Monolithic-v0"]
KWARGS = {"masked_action": "default", "level": 0, "seeds": [0, 1, 2]}

#: Advice on the observation layouts (MADS ``conflicts`` looks like an image, MAPF is 2-D, MADS
#: ``global`` has an infinite upper bound), not failures; the project's extractors handle them.
LAYOUT_ADVICE = [
    r".*observation conflicts is an image",
    r".*observation space conflicts is an image",
    r".*Treating image space as channels-last",
    r".*minimal resolution for an image",
    r".*unconventional shape",
    r".*Box observation space maximum value is infinity",
]


def _sb3(env):
    sb3_check_env(env, warn=True, skip_render_check=False)


def _gymnasium(env):
    # Gymnasium's checker wants the raw env (it warns about wrappers), which keeps its spec.
    gymnasium_check_env(env.unwrapped)


@pytest.mark.parametrize("checker", [_sb3, _gymnasium], ids=["sb3", "gymnasium"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_registered_view_passes_env_checker(env_id, checker):
    env = gym.make(env_id, **KWARGS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for pattern in LAYOUT_ADVICE:
            warnings.filterwarnings("ignore", message=pattern)
        checker(env)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeded_reset_restarts_the_seed_cycle(env_id):
    env = gym.make(env_id, **KWARGS)
    assert env.reset(seed=5)[1]["level_seed"] == 0
    assert env.reset()[1]["level_seed"] == 1
    assert env.reset(seed=5)[1]["level_seed"] == 0
    assert env.reset()[1]["level_seed"] == 1
    assert env.reset()[1]["level_seed"] == 2
    assert env.reset()[1]["level_seed"] == 0
