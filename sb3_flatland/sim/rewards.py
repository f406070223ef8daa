"""The views' reward: one global objective, paid out decision by decision.

The global reward of a stretch of simulation is

``flatland · Σ Flatland rewards / (T_max · n)  +  arrival · Δarrived / n  −  delay · Σ new arrival delays / (T_max · n)
−  deadlock · Δdeadlocked / n  −  cancellation · cancelled_at_end / n``

With the defaults below the terms of an episode add up to
``(normalised reward − 1) + success rate − deadlock rate``: Flatland's own score (its rewards
already charge cancelled and unfinished trains their travel time / delay) plus a bonus for every
arrival and a penalty for every deadlock, each worth one train's share.

A view's decision is rewarded with the global reward accrued since that view's previous decision
(the reward accrued before its first decision goes to the first one), so the rewards of an episode
sum exactly to :meth:`GlobalReward.episode_return`.

**Per-train credit** (``credit="train"``, :class:`TrainReward`): train ``i`` is paid its own terms, each worth
one train (not a share),

``arrival · [i arrived]  −  delay · (its arrival delay) / T_max  −  deadlock · [i deadlocked]
−  cancellation · [i never departed, at the end]  +  progress · (cells it came closer to its target) / (its start
distance)``

plus ``global_share`` times the global reward. Summed over the trains, the own terms of a stretch are ``n`` times
the global reward's arrival, delay, deadlock and cancellation terms of the same stretch.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.sim.metrics import EpisodeMetrics
from sb3_flatland.sim.simulator import Simulator

_DONE = int(TrainState.DONE)
#: How a decision is credited (:class:`RewardConfig`'s ``credit``).
CREDITS = ("global", "train")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the global reward's terms (all per train share, see the module docstring).

    :param flatland: Flatland's reward normalised by T_max · trains (default 1).
    :param arrival: bonus per arrived train / trains (default 1).
    :param delay: penalty per step of arrival delay / (T_max · trains) (default 0: Flatland's reward already charges lateness).
    :param deadlock: penalty per deadlocked train / trains (default 1).
    :param cancellation: penalty per train never dispatched, at the end / trains (default 0: Flatland charges it).
    :param credit: ``global`` (default: every decision is paid the global reward) or ``train`` (each train its own
        terms plus ``global_share`` of the global reward; :class:`TrainReward`).
    :param global_share: with ``credit="train"``, the weight of the global reward added to a train's own terms.
    :param progress: with ``credit="train"``, the bonus for coming the whole start distance closer to the target
        (paid cell by cell; default 0).
    """

    flatland: float = 1.0
    arrival: float = 1.0
    delay: float = 0.0
    deadlock: float = 1.0
    cancellation: float = 0.0
    credit: str = "global"
    global_share: float = 0.1
    progress: float = 0.0

    def __post_init__(self) -> None:
        if self.credit not in CREDITS:
            raise ValueError(f"credit={self.credit!r}: use one of {', '.join(CREDITS)}")

    @classmethod
    def from_dict(cls, d: dict | None) -> "RewardConfig":
        if d is None:
            return cls()
        if isinstance(d, RewardConfig):
            return d
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown reward weight(s) {unknown}; known: {sorted(known)}")
        try:
            return cls(**{k: str(v) if k == "credit" else float(v) for k, v in d.items()})
        except (TypeError, ValueError) as e:
            raise ValueError(f"bad reward weights {d}: {e}") from None


def arrivals(sim: Simulator) -> tuple[np.ndarray, np.ndarray]:
    """(bool ``[n]``: arrived so far, float64 ``[n]``: its arrival delay in steps, 0 for a train not arrived)."""
    arrival = np.array([a.arrival_time if a.arrival_time is not None else -1 for a in sim.env.agents], dtype=np.int64)
    arrived = arrival >= 0
    return arrived, np.where(arrived, np.maximum(0, arrival - sim.latest_arrival), 0).astype(np.float64)


class GlobalReward:
    """Turns a simulator's progress into global reward increments.

    :param sim: the simulator at the start of the episode.
    :param config: term weights.
    """

    def __init__(self, sim: Simulator, config: RewardConfig) -> None:
        self.config = config
        self.sim = sim
        self._scale_time = 1.0 / (sim.max_episode_steps * sim.n_trains)
        self._scale_train = 1.0 / sim.n_trains
        self._arrived, self._delay, self._deadlocked = self._counts()
        self._flatland_seen = sim.total_reward
        self._cancel_paid = False

    def _counts(self) -> tuple[int, float, int]:
        arrived, delay = arrivals(self.sim)
        return int(arrived.sum()), float(delay.sum()), int((self.sim.deadlock_step >= 0).sum())

    def collect(self) -> float:
        """Global reward accrued since the previous call."""
        c, sim = self.config, self.sim
        arrived, delay, deadlocked = self._counts()
        r = c.flatland * (sim.total_reward - self._flatland_seen) * self._scale_time
        r += c.arrival * (arrived - self._arrived) * self._scale_train
        r -= c.delay * (delay - self._delay) * self._scale_time
        r -= c.deadlock * (deadlocked - self._deadlocked) * self._scale_train
        if sim.done and not self._cancel_paid:
            r -= c.cancellation * int((sim.departure_step < 0).sum()) * self._scale_train
            self._cancel_paid = True
        self._arrived, self._delay, self._deadlocked = arrived, delay, deadlocked
        self._flatland_seen = sim.total_reward
        return float(r)

    @staticmethod
    def episode_return(metrics: EpisodeMetrics, config: RewardConfig, total_delay: float) -> float:
        """The sum of an episode's global rewards, from its metrics (``total_delay`` in steps over arrived trains)."""
        c = config
        return (
            c.flatland * (metrics.normalized_reward - 1.0)
            + c.arrival * metrics.success_rate
            - c.delay * total_delay / (metrics.max_episode_steps * metrics.n_trains)
            - c.deadlock * metrics.deadlock_rate
            - c.cancellation * metrics.cancelled_rate
        )


class TrainReward:
    """Turns a simulator's progress into per-train reward increments: each train's own terms (module docstring).

    :param sim: the simulator at the start of the episode.
    :param config: term weights (``arrival``, ``delay``, ``deadlock``, ``cancellation``, ``progress``; ``flatland``
        is a global term only).
    """

    def __init__(self, sim: Simulator, config: RewardConfig) -> None:
        self.config = config
        self.sim = sim
        self._start_dist = np.maximum(self._distances(), 1).astype(np.float64)
        self._dist = self._distances()
        self._arrived, self._delay, self._deadlocked = self._state()
        self._cancel_paid = False

    def _distances(self) -> np.ndarray:
        """int64 ``[n]``: cells to the target along the planned path (0 once arrived)."""
        sim = self.sim
        pos = sim.positions
        state = np.where(pos >= 0, pos, sim.start_state)
        dist = sim.dist[sim.target_index, state].astype(np.int64)
        return np.where(sim.train_states == _DONE, 0, np.minimum(dist, np.iinfo(np.int32).max))

    def _state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arrived, delay = arrivals(self.sim)
        return arrived, delay, self.sim.deadlock_step >= 0

    def collect(self) -> np.ndarray:
        """float64 ``[n]``: each train's own reward accrued since the previous call."""
        c, sim = self.config, self.sim
        arrived, delay, deadlocked = self._state()
        r = c.arrival * (arrived & ~self._arrived)
        r = r - c.delay * (delay - self._delay) / sim.max_episode_steps
        r = r - c.deadlock * (deadlocked & ~self._deadlocked)
        if c.progress:
            dist = self._distances()
            r = r + c.progress * (self._dist - dist) / self._start_dist
            self._dist = dist
        if sim.done and not self._cancel_paid:
            r = r - c.cancellation * (sim.departure_step < 0)
            self._cancel_paid = True
        self._arrived, self._delay, self._deadlocked = arrived, delay, deadlocked
        return r.astype(np.float64)
