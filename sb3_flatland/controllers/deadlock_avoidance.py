"""The Deadlock-Avoidance baseline of flatland-baselines, run on our envs and scored by our metrics."""

from __future__ import annotations

from flatland_baselines.deadlock_avoidance_heuristic.policy import deadlock_avoidance_policy as dla

from sb3_flatland.controllers.base import FlatlandController
from sb3_flatland.sim.simulator import Simulator


class DeadlockAvoidanceController(FlatlandController):
    """flatland-baselines' ``DeadLockAvoidancePolicy`` (default parameters).

    The policy reads the whole env (as with its ``FullEnvObservation``) and caches it, so a fresh
    instance is made per episode; its module-level LRU caches are cleared too.

    :param policy_kwargs: keyword arguments of ``DeadLockAvoidancePolicy``.
    """

    name = "dla"

    def __init__(self, **policy_kwargs) -> None:
        self.policy_kwargs = policy_kwargs
        self.policy: dla.DeadLockAvoidancePolicy | None = None

    def reset(self, sim: Simulator) -> None:
        dla._send_flatland_deadlock_avoidance_policy_data_change_signal_to_reset_lru_cache()
        self.policy = dla.DeadLockAvoidancePolicy(**self.policy_kwargs)

    def flatland_actions(self, sim: Simulator) -> dict[int, int]:
        if self.policy is None:
            self.reset(sim)
        n = sim.n_trains
        actions = self.policy.act_many(list(range(n)), [sim.env] * n)
        return {h: (a.value if hasattr(a, "value") else int(a)) for h, a in actions.items()}
