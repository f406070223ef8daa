"""sb3_flatland: semi-hierarchical dispatching (MADS) and routing (MAPF) on Flatland-RL with Stable-Baselines3."""

from __future__ import annotations

import gymnasium as gym

__version__ = "0.1.0"

#: Gymnasium ids of the views (kwargs: level, seeds / seed_range, partner, reward, ...).
ENV_IDS = {
    "sb3_flatland/Dispatch-v0": "sb3_flatland.envs.dispatch:DispatchView",
    "sb3_flatland/Routing-v0": "sb3_flatland.envs.routing:RoutingView",
    "sb3_flatland/Monolithic-v0": "sb3_flatland.envs.monolithic:MonolithicView",
    # Both layers, one step per simulator timestep, the conflict graph as observation.
    "sb3_flatland/Timestep-v0": "sb3_flatland.envs.timestep:TimestepView",
}

for _id, _entry in ENV_IDS.items():
    if _id not in gym.registry:
        # No time limit wrapper: Flatland's own horizon T_max ends every episode.
        gym.register(id=_id, entry_point=_entry, disable_env_checker=True)
