"""The paper's dispatching (MADS) network as an SB3 features extractor."""

from __future__ import annotations

from typing import Sequence

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_flatland.nets.common import InvalidNetConfigError, check_widths, get_activation, masked_mean, mlp

#: Keys the MADS observation ``Dict`` space must hold.
MADS_KEYS = ("global", "conflicts", "active_mask")


def _mads_dims(observation_space: spaces.Space) -> tuple[int, int, int, int]:
    """Read ``(global_dim, n_slots, k, conflict_dim)`` from a MADS observation space.

    :raises InvalidNetConfigError: if the space is not a ``Dict`` of Boxes with the expected keys and shapes.
    """
    if not isinstance(observation_space, spaces.Dict):
        raise InvalidNetConfigError(f"MadsExtractor needs a gymnasium Dict space, got {observation_space!r}")
    missing = [key for key in MADS_KEYS if key not in observation_space.spaces]
    if missing:
        raise InvalidNetConfigError(
            f"MadsExtractor observation space lacks key(s) {missing}; has {list(observation_space.spaces)}"
        )
    shapes = {}
    for key in MADS_KEYS:
        sub = observation_space[key]
        if not isinstance(sub, spaces.Box):
            raise InvalidNetConfigError(f"MadsExtractor: {key!r} must be a Box, got {sub!r}")
        shapes[key] = sub.shape
    g, c, m = shapes["global"], shapes["conflicts"], shapes["active_mask"]
    if len(g) != 1 or len(c) != 3 or len(m) != 1 or m[0] != c[0] or min(g + c) < 1:
        raise InvalidNetConfigError(
            "MadsExtractor needs global (G,), conflicts (n_slots, k, C) and active_mask (n_slots,) with "
            f"G, n_slots, k, C >= 1; got global {g}, conflicts {c}, active_mask {m}"
        )
    return g[0], c[0], c[1], c[2]


class MadsExtractor(BaseFeaturesExtractor):
    """Dispatching network: embeds global features and per-(active train, candidate path) conflicts.

    Conflict features of each (slot, path) pair are embedded independently and averaged over the
    active-train slots, so the result does not depend on how many trains are active nor on their slot
    order; the ``k`` candidate paths keep their order (path ``i`` is the i-th shortest).

    Observation (a ``gymnasium.spaces.Dict``, float32, batched by SB3 to a leading ``B`` axis):

    - ``"global"``: ``(B, G)`` global features (``G = 5`` in the paper's observation).
    - ``"conflicts"``: ``(B, n_slots, k, C)``, ``C = 3`` conflict features per slot and candidate path.
    - ``"active_mask"``: ``(B, n_slots)``, 1.0 where the slot holds an active train, 0.0 for padding
      (read as ``> 0.5``). Padding slots never influence the output; with no active train at all the
      pooled conflict embedding is zero.

    :param observation_space: the Dict space above; ``G``, ``n_slots``, ``k`` and ``C`` are read from it.
    :param embed_dim: width of the global and conflict embeddings.
    :param net_arch: widths of the dense layers after the concatenation; ``features_dim`` is the last
        one (or ``(k + 1) * embed_dim`` when empty).
    :param activation: activation name used after every layer (see :data:`~sb3_flatland.nets.common.ACTIVATIONS`);
        the paper uses tanh for MADS.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        embed_dim: int = 128,
        net_arch: Sequence[int] = (256, 128),
        activation: str = "tanh",
    ) -> None:
        global_dim, n_slots, k, conflict_dim = _mads_dims(observation_space)
        (embed_dim,) = check_widths((embed_dim,), "embed_dim")
        net_arch = check_widths(net_arch)
        act = get_activation(activation)
        concat_dim = (k + 1) * embed_dim
        super().__init__(observation_space, features_dim=net_arch[-1] if net_arch else concat_dim)
        self.n_slots, self.k = n_slots, k
        self.global_embed = nn.Sequential(nn.Linear(global_dim, embed_dim), act())
        self.conflict_embed = nn.Sequential(nn.Linear(conflict_dim, embed_dim), act())
        self.head = mlp(concat_dim, net_arch, activation)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """:param observations: batched Dict observation (see the class docstring).

        :return: ``(B, features_dim)`` float features.
        """
        g = self.global_embed(observations["global"])  # (B, E)
        c = self.conflict_embed(observations["conflicts"])  # (B, n_slots, k, E)
        active = (observations["active_mask"] > 0.5)[:, :, None, None]  # (B, n_slots, 1, 1)
        pooled = masked_mean(c, active, dim=1)  # (B, k, E)
        return self.head(torch.cat([pooled.flatten(1), g], dim=1))
