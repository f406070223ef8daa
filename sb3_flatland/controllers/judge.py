"""The judge: a dispatcher that releases a train when it predicts the train will arrive.

At every timestep the waiting trains are scored by a learned ``P(arrive | released now)``
(:class:`~sb3_flatland.nets.judge.JudgeNet`) and considered best first; each is released while its probability,
re-scored with the trains released before it in the same timestep, is at least the threshold (after JBR_HSE's
judge, the 2020 Flatland challenge's RL-track winner). The judge is trained on its own roll-outs behind the router
it dispatches for (:mod:`sb3_flatland.training.judge`), so that its estimate is calibrated to that router.

Without a network the judge is the conflict-aware rule (:class:`~sb3_flatland.controllers.conflict_aware.
ConflictAwareDispatcher`, k=2, margin 0): probability 0 where a candidate path meets an active or an
already-released train head-on, else 1. The training loop starts from it.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller
from sb3_flatland.nets.judge import JudgeNet, load_judge
from sb3_flatland.observations.judge import JUDGE_FEATURES, RELEASED_HEAD_ON, ReleaseFeatures
from sb3_flatland.sim.conflicts import Reservations
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction
from sb3_flatland.sim.simulator import Simulator

_DISPATCH, _WAIT = int(DispatchAction.DISPATCH), int(DispatchAction.WAIT)
_HEAD_ON_PATHS = JUDGE_FEATURES.index("head_on_paths")


def _rule_releases(rows: np.ndarray) -> np.ndarray:
    """bool ``[m]``: whether the conflict-aware rule releases each row's train (no candidate path meets an active or
    an already-released train head-on)."""
    return ~((rows[:, _HEAD_ON_PATHS] > 0) | (rows[:, RELEASED_HEAD_ON] > 0))


class JudgeDispatcher(Controller):
    """Release the waiting trains whose predicted chance of arriving is at least ``threshold``.

    :param net: the judge's network (None: the conflict-aware rule).
    :param threshold: release threshold in [0, 1] (None: the network's own, for the episode's train count where it
        has one per count, :meth:`~sb3_flatland.nets.judge.JudgeNet.setting`; 0.5 for the rule).
    :param margin: how sure the judge must be to overrule the conflict-aware rule (None: the network's own, as the
        threshold; 0 for the rule): it
        releases a train the rule would hold when its probability is at least ``threshold + margin``, and holds one
        the rule would release when it is below ``threshold - margin`` (0: the judge alone; 1: the rule).
    :param explore: probability of releasing a train the judge would hold (for the roll-outs it learns from).
    :param seed: seed of the exploration's generator (reset with every episode, so episodes replay exactly).
    :param record: keep :attr:`releases`: one ``(handle, timestep, features, probability, explored)`` per release.
    :param name: how records name it.
    """

    kinds = frozenset({DecisionKind.DISPATCH})

    def __init__(self, net: Optional[JudgeNet] = None, threshold: Optional[float] = None, explore: float = 0.0,
                 seed: int = 0, record: bool = False, name: str = "judge", margin: Optional[float] = None) -> None:
        # Left unset, they are the network's own, per episode where it has a setting per train count (reset).
        self._own = (threshold is None, margin is None)
        threshold = (net.threshold if net is not None else 0.5) if threshold is None else float(threshold)
        margin = (net.margin if net is not None else 0.0) if margin is None else float(margin)
        if not 0.0 <= threshold <= 1.0:
            raise ValueError(f"threshold={threshold!r} must be in [0, 1]")
        if not 0.0 <= margin <= 1.0:
            raise ValueError(f"margin={margin!r} must be in [0, 1]")
        self.margin = margin
        if not 0.0 <= explore <= 1.0:
            raise ValueError(f"explore={explore!r} must be in [0, 1]")
        self.net = net
        self.threshold = threshold
        self.explore = float(explore)
        self.seed = int(seed)
        self.record = record
        self.name = name
        self.features = ReleaseFeatures()
        self.releases: list[tuple[int, int, np.ndarray, float, bool]] = []
        self._rng = np.random.default_rng(self.seed)

    @classmethod
    def load(cls, path: str, **kwargs) -> "JudgeDispatcher":
        """The judge saved at ``path`` (:func:`~sb3_flatland.nets.judge.save_judge`), named by its path.

        :raises PartnerModelError: for a file that is not a saved judge.
        """
        net, _ = load_judge(path)
        kwargs.setdefault("name", str(path))
        return cls(net, **kwargs)

    @property
    def stateless(self) -> bool:  # exploration draws from a generator
        return self.explore == 0.0

    def __repr__(self) -> str:
        what = "rule" if self.net is None else "net"
        return f"JudgeDispatcher({what}, threshold={self.threshold:g}, margin={self.margin:g}, explore={self.explore:g})"

    def reset(self, sim: Simulator) -> None:
        if self.net is not None and self.net.by_trains:
            threshold, margin = self.net.setting(sim.n_trains)
            self.threshold = threshold if self._own[0] else self.threshold
            self.margin = margin if self._own[1] else self.margin
        self.releases = []
        self._rng = np.random.default_rng(self.seed)

    def probabilities(self, rows: np.ndarray) -> np.ndarray:
        """float64 ``[m]``: the judge's probability of feature rows ``[m, n_features]`` (the rule's: 0 or 1)."""
        if self.net is None:
            return _rule_releases(rows).astype(np.float64)
        return self.net.predict(rows)

    def _bar(self, row: np.ndarray) -> float:
        """The probability ``row``'s train needs to be released: ``threshold`` moved by ``margin`` away from the
        rule's answer."""
        if not self.margin:
            return self.threshold
        return self.threshold - self.margin if _rule_releases(row[None])[0] else self.threshold + self.margin

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        actions = {d.handle: _WAIT for d in decisions}
        free = [d.handle for d in decisions if d.mask[_DISPATCH]]
        if not free:
            return actions
        rows = self.features.build(sim, free)
        first = self.probabilities(rows)
        released, n_released = Reservations(sim, handles=[]), 0
        for i in np.argsort(-first, kind="stable").tolist():
            h = free[i]
            row = self.features.with_released(sim, rows[i], h, released, n_released)
            p = float(self.probabilities(row[None])[0]) if n_released else float(first[i])
            bar = self._bar(row)
            explored = p < bar and self.explore > 0 and bool(self._rng.random() < self.explore)
            if p >= bar or explored:
                actions[h] = _DISPATCH
                released.add(h, sim.planned_path(h), offset=1)
                n_released += 1
                if self.record:
                    self.releases.append((h, sim.elapsed_steps, row, p, explored))
        return actions
