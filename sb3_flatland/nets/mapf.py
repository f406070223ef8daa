"""The paper's routing (MAPF) network as an SB3 features extractor."""

from __future__ import annotations

from typing import Optional, Sequence

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_flatland.nets.common import InvalidNetConfigError, check_widths, get_activation, mlp


def presence_key_padding_mask(presence: torch.Tensor) -> torch.Tensor:
    """Key padding mask for attention over rows: True (= ignore) where a row is absent.

    A sample whose rows are *all* absent gets no masking at all: attending over nothing gives a
    softmax of all ``-inf``, i.e. NaN, whose gradient would poison the whole batch even if the output
    were zeroed afterwards. Its rows' outputs are zeroed anyway, so what they attend to is irrelevant.

    :param presence: ``(B, R)`` bool, True where the row holds a train.
    :return: ``(B, R)`` bool mask for ``src_key_padding_mask``.
    """
    absent = ~presence
    return absent & ~absent.all(dim=1, keepdim=True)


class MapfExtractor(BaseFeaturesExtractor):
    """Routing network: row embeddings, one self-attention block across rows, then a dense stack.

    Observation: ``(B, R, F)`` float32 (``R = 3``, ``F = 53`` in the paper): row 0 is the deciding
    train, rows 1..R-1 the first trains met on its planned and alternative branches. Feature 0 of each
    row is a presence flag (1.0 for a train, 0.0 for padding; read as ``> 0.5``).

    Per row: ``Linear(F, embed_dim)``; then ``h = dropout(x + encoder_layer(x))`` where
    ``encoder_layer`` is one ``nn.TransformerEncoderLayer`` (post-norm, with its own internal residuals
    and dropout) and the outer residual follows the paper. Absent rows are excluded as attention keys
    and their outputs are set to zero, so the values in padding rows never reach the output. The
    ``R * embed_dim`` flattening then goes through ``net_arch``.

    Dropout is active only in ``train()`` mode; SB3 puts the policy in ``train()`` during updates and
    ``eval()`` for rollouts and ``predict``, so collected actions are deterministic given the sample.

    :param observation_space: ``Box`` of shape ``(R, F)``, ``F >= 1``.
    :param embed_dim: row embedding width (``d_model``); must be divisible by ``n_heads``.
    :param n_heads: attention heads.
    :param ff_dim: feed-forward width inside the encoder layer; ``None`` means ``2 * embed_dim``.
    :param dropout: dropout rate inside the encoder layer and after the outer residual.
    :param net_arch: widths of the dense layers; ``features_dim`` is the last one (or ``R * embed_dim``
        when empty).
    :param activation: activation of the dense layers (see :data:`~sb3_flatland.nets.common.ACTIVATIONS`).
        The encoder layer keeps PyTorch's default ReLU.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        embed_dim: int = 512,
        n_heads: int = 16,
        ff_dim: Optional[int] = None,
        dropout: float = 0.1,
        net_arch: Sequence[int] = (512, 256, 128),
        activation: str = "relu",
    ) -> None:
        shape = getattr(observation_space, "shape", None)
        if not isinstance(observation_space, spaces.Box) or len(shape) != 2 or min(shape) < 1:
            raise InvalidNetConfigError(
                f"MapfExtractor needs a Box of shape (R, F) with R, F >= 1, got shape {shape} ({observation_space!r})"
            )
        n_rows, n_features = shape
        embed_dim, n_heads = check_widths((embed_dim, n_heads), "embed_dim and n_heads")
        if embed_dim % n_heads:
            raise InvalidNetConfigError(f"embed_dim ({embed_dim}) must be divisible by n_heads ({n_heads})")
        (ff_dim,) = check_widths((2 * embed_dim if ff_dim is None else ff_dim,), "ff_dim")
        if not 0.0 <= dropout < 1.0:
            raise InvalidNetConfigError(f"dropout must lie in [0, 1), got {dropout}")
        net_arch = check_widths(net_arch)
        get_activation(activation)  # fail before building anything
        flat_dim = n_rows * embed_dim
        super().__init__(observation_space, features_dim=net_arch[-1] if net_arch else flat_dim)
        self.n_rows = n_rows
        self.embed = nn.Linear(n_features, embed_dim)
        self.attention = nn.TransformerEncoderLayer(
            d_model=embed_dim, nhead=n_heads, dim_feedforward=ff_dim, dropout=dropout, batch_first=True
        )
        self.dropout = nn.Dropout(dropout)
        self.head = mlp(flat_dim, net_arch, activation)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """:param observations: ``(B, R, F)`` float rows, feature 0 the presence flag.

        :return: ``(B, features_dim)`` float features.
        """
        present = observations[..., 0] > 0.5  # (B, R)
        x = self.embed(observations)  # (B, R, E)
        h = x + self.attention(x, src_key_padding_mask=presence_key_padding_mask(present))
        h = self.dropout(h)
        h = torch.where(present[..., None], h, torch.zeros((), dtype=h.dtype, device=h.device))
        return self.head(h.flatten(1))
