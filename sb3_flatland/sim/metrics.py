"""Per-episode metrics (paper Table "Evaluation metrics") plus Flatland's normalised reward.

- success rate: arrived trains / trains.
- deadlock rate: trains that ended deadlocked (could never move again) / trains.
- cancelled rate: trains that never entered the map / trains.
- stuck rate: trains still on the map at the end, neither arrived nor deadlocked / trains (late, or waiting for
  each other: under the shield, trains it holds that never get a free track).
- arrival delay: mean over arrived trains of ``max(0, arrival_step - latest_arrival)``, in steps;
  bounded by the episode length T_max. NaN when no train arrived.
- normalised reward: ``1 + sum of all per-step rewards / (T_max * n_trains)``, as Flatland's
  evaluation service computes it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

#: The four metrics of the paper, in its order, with the direction that is better.
PAPER_METRICS = {
    "success_rate": "higher",
    "deadlock_rate": "lower",
    "cancelled_rate": "lower",
    "arrival_delay": "lower",
}


@dataclass(frozen=True)
class EpisodeMetrics:
    """Outcome of one episode.

    :param n_trains: trains in the episode.
    :param max_episode_steps: T_max of the timetable.
    :param elapsed_steps: timesteps simulated.
    :param n_arrived: trains that reached their target.
    :param n_deadlocked: trains deadlocked at the end.
    :param n_cancelled: trains that never departed.
    :param n_in_transit: trains on the map, neither arrived nor deadlocked, at the end.
    :param arrival_delay: mean delay of arrived trains in steps (NaN if none arrived).
    :param total_reward: sum of Flatland's rewards over all trains and steps.
    :param normalized_reward: Flatland's normalised reward (1 is perfect).
    :param n_decisions: decisions asked of controllers (dispatch + routing).
    :param n_malfunctions: malfunctions that started during the episode.
    :param n_shield_holds: decisions the shield left with no move (only Wait or Stop) where the decision set allowed
        one (0 unshielded; :mod:`sb3_flatland.sim.shield`).
    """

    n_trains: int
    max_episode_steps: int
    elapsed_steps: int
    n_arrived: int
    n_deadlocked: int
    n_cancelled: int
    n_in_transit: int
    arrival_delay: float
    total_reward: float
    normalized_reward: float
    n_decisions: int
    n_malfunctions: int
    n_shield_holds: int = 0

    @property
    def success_rate(self) -> float:
        return self.n_arrived / self.n_trains

    @property
    def deadlock_rate(self) -> float:
        return self.n_deadlocked / self.n_trains

    @property
    def cancelled_rate(self) -> float:
        return self.n_cancelled / self.n_trains

    @property
    def stuck_rate(self) -> float:
        return self.n_in_transit / self.n_trains

    def as_dict(self) -> dict:
        """All fields plus the four rates, for CSV rows."""
        d = asdict(self)
        d.update(success_rate=self.success_rate, deadlock_rate=self.deadlock_rate, cancelled_rate=self.cancelled_rate,
                 stuck_rate=self.stuck_rate)
        return d

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)] + ["success_rate", "deadlock_rate", "cancelled_rate", "stuck_rate"]


def compute_metrics(
    *,
    arrival_time: np.ndarray,
    latest_arrival: np.ndarray,
    deadlocked: np.ndarray,
    departed: np.ndarray,
    max_episode_steps: int,
    elapsed_steps: int,
    total_reward: float,
    n_decisions: int,
    n_malfunctions: int,
    n_shield_holds: int = 0,
) -> EpisodeMetrics:
    """Compute :class:`EpisodeMetrics` from per-train outcome arrays.

    :param arrival_time: int array ``[n]``, arrival step or -1 for trains that did not arrive.
    :param latest_arrival: int array ``[n]``, each train's scheduled latest arrival step.
    :param deadlocked: bool array ``[n]``, deadlocked at the end of the episode.
    :param departed: bool array ``[n]``, entered the map at some point.
    """
    n = int(arrival_time.shape[0])
    arrived = arrival_time >= 0
    n_arrived = int(arrived.sum())
    delays = np.maximum(0, arrival_time[arrived] - latest_arrival[arrived])
    delay = float(delays.mean()) if n_arrived else math.nan
    deadlocked = deadlocked & ~arrived
    cancelled = ~departed
    in_transit = departed & ~arrived & ~deadlocked
    return EpisodeMetrics(
        n_trains=n,
        max_episode_steps=int(max_episode_steps),
        elapsed_steps=int(elapsed_steps),
        n_arrived=n_arrived,
        n_deadlocked=int(deadlocked.sum()),
        n_cancelled=int(cancelled.sum()),
        n_in_transit=int(in_transit.sum()),
        arrival_delay=delay,
        total_reward=float(total_reward),
        normalized_reward=1.0 + float(total_reward) / (max_episode_steps * n),
        n_decisions=int(n_decisions),
        n_malfunctions=int(n_malfunctions),
        n_shield_holds=int(n_shield_holds),
    )
