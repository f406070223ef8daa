"""The judge's network: the probability that a train released now arrives, from its release features.

A small MLP over the standardised features of :mod:`sb3_flatland.observations.judge`, one logit per train. A
saved judge (``*.judge``, a ``torch.save`` of plain tensors and numbers) holds the weights, the feature
standardisation, the feature names it was trained on, its release threshold and its margin, and optionally a
(threshold, margin) per train count, chosen on validation seeds of each level (:attr:`JudgeNet.by_trains`).
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from sb3_flatland.errors import PartnerModelError
from sb3_flatland.nets.common import mlp
from sb3_flatland.observations.judge import JUDGE_FEATURES
from sb3_flatland.specs import JUDGE_SUFFIX


class JudgeNet(nn.Module):
    """``P(arrive | released now)`` of each row of features.

    :param n_features: features per row.
    :param hidden: widths of the hidden layers.
    :param threshold: release threshold carried with the weights (set by the training loop on validation seeds).
    :param margin: how sure the judge must be to overrule the conflict-aware rule (also set on validation seeds;
        :class:`~sb3_flatland.controllers.judge.JudgeDispatcher`).
    :param by_trains: ``{n_trains: (threshold, margin)}``: the setting of episodes of that many trains, in place of
        ``threshold`` and ``margin`` (:meth:`setting`; empty: those two everywhere).
    """

    def __init__(self, n_features: int = len(JUDGE_FEATURES), hidden: Sequence[int] = (64, 64),
                 threshold: float = 0.5, margin: float = 0.0,
                 by_trains: Mapping[int, tuple[float, float]] | None = None) -> None:
        super().__init__()
        self.hidden = [int(h) for h in hidden]
        self.body = nn.Sequential(mlp(n_features, self.hidden, "relu"), nn.Linear(self.hidden[-1] if self.hidden else n_features, 1))
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))
        self.threshold = float(threshold)
        self.margin = float(margin)
        self.by_trains = check_by_trains(by_trains or {})

    def setting(self, n_trains: int) -> tuple[float, float]:
        """(threshold, margin) for an episode of ``n_trains`` trains: the :attr:`by_trains` entry of the largest
        count <= ``n_trains`` (for fewer trains than every count, the smallest count's); without a table, the
        judge's own ``threshold`` and ``margin``."""
        if not self.by_trains:
            return self.threshold, self.margin
        counts = sorted(self.by_trains)
        below = [c for c in counts if c <= n_trains]
        return self.by_trains[below[-1] if below else counts[0]]

    def set_standardisation(self, x: np.ndarray) -> None:
        """Standardise inputs with the mean and std of ``x`` (float32 ``[m, n_features]``)."""
        t = torch.as_tensor(x, dtype=torch.float32)
        self.mean.copy_(t.mean(dim=0))
        self.std.copy_(t.std(dim=0).clamp_min(1e-3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits ``[m]`` of float32 features ``[m, n_features]``."""
        return self.body((x - self.mean) / self.std).squeeze(-1)

    @torch.no_grad()
    def predict(self, x: np.ndarray) -> np.ndarray:
        """float64 ``[m]`` probabilities of float32 features ``[m, n_features]``."""
        return torch.sigmoid(self(torch.as_tensor(np.asarray(x, dtype=np.float32)))).double().numpy()


def check_by_trains(by_trains: Mapping[int, Sequence[float]]) -> dict[int, tuple[float, float]]:
    """``by_trains`` as ``{int: (float, float)}``.

    :raises ValueError: for a train count below 1, or a threshold or margin outside [0, 1].
    """
    out = {}
    for n, setting in by_trains.items():
        t, m = (float(v) for v in setting)
        if int(n) < 1 or not (0.0 <= t <= 1.0 and 0.0 <= m <= 1.0):
            raise ValueError(f"by_trains {{{n}: {tuple(setting)}}}: a train count >= 1 and a threshold and margin "
                             "in [0, 1]")
        out[int(n)] = (t, m)
    return dict(sorted(out.items()))


def save_judge(net: JudgeNet, path: Path | str, meta: dict[str, Any] | None = None) -> Path:
    """Write ``net`` (with its threshold) and ``meta`` (plain values: how it was made) to ``path``."""
    path = Path(path)
    if path.suffix != JUDGE_SUFFIX:
        raise ValueError(f"a judge's file name ends with {JUDGE_SUFFIX}, not {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"state_dict": net.state_dict(), "hidden": net.hidden, "features": list(JUDGE_FEATURES),
                "threshold": net.threshold, "margin": net.margin,
                "by_trains": [[n, t, m] for n, (t, m) in net.by_trains.items()], "meta": dict(meta or {})}, tmp)
    tmp.replace(path)  # a run interrupted mid-write keeps the previous judge
    return path


def load_judge(path: Path | str) -> tuple[JudgeNet, dict[str, Any]]:
    """The judge saved at ``path`` and its meta.

    :raises PartnerModelError: for a missing or unreadable file, or one trained on other features.
    """
    path = Path(path)
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
        features, hidden = saved["features"], saved["hidden"]
    except (OSError, RuntimeError, KeyError, TypeError, pickle.UnpicklingError, EOFError) as e:
        raise PartnerModelError(f"{path}: not a saved judge ({e})") from None
    if list(features) != list(JUDGE_FEATURES):
        raise PartnerModelError(f"{path}: a judge of other features ({len(features)}); retrain it")
    by_trains = {int(n): (t, m) for n, t, m in saved.get("by_trains", [])}
    net = JudgeNet(len(features), hidden, saved["threshold"], saved.get("margin", 0.0), by_trains)
    net.load_state_dict(saved["state_dict"])
    net.eval()
    return net, saved["meta"]
