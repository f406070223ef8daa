"""A child-sum TreeLSTM over the monolithic view's depth-2 tree, as an SB3 features extractor.

Child-sum TreeLSTM: Tai, Socher & Manning (2015), "Improved Semantic Representations From
Tree-Structured Long Short-Term Memory Networks"; used on Flatland tree observations by Jiang et al.
(2022), "Multi-agent path finding via tree LSTM".

The tree is read from the monolithic observation (float32 ``[66]``, see
:mod:`sb3_flatland.observations.monolithic` and :mod:`sb3_flatland.observations.mapf`):

- root: the train, block A (indices 0-8) plus the TrainState one-hot (53-59): 16 features;
- its two children, the depth-1 branches: planned (9-22 and its Flatland action one-hot 60-62) and
  alternative (23-36 and 63-65), 17 features each;
- the two children of each depth-1 branch, the depth-2 sub-branches: planned -> planned (37-40) and
  planned -> alternative (41-44) under the planned branch, alternative -> planned (45-48) and
  alternative -> alternative (49-52) under the alternative one, 4 features each.

The first feature of every branch node is ``exists`` (read as ``> 0.5``); the root always exists.
"""

from __future__ import annotations

from typing import Optional, Sequence

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_flatland.nets.common import InvalidNetConfigError, check_widths, get_activation, mlp
from sb3_flatland.observations.monolithic import N_MONOLITHIC, N_TURNS

#: Observation length the extractor expects (53 tree features, 7 state one-hot, 2 x 3 branch actions).
N_OBS = N_MONOLITHIC
#: Slices of the observation read by each tree level.
ROOT_TRAIN = slice(0, 9)
ROOT_STATE = slice(53, 60)
DEPTH1 = slice(9, 37)  # 2 nodes x 14
DEPTH1_TURN = slice(60, 66)  # 2 nodes x 3: the Flatland action that takes each branch
DEPTH2 = slice(37, 53)  # 4 nodes x 4 (2 per depth-1 node)
N_BRANCH = 14  # features of a depth-1 branch in the tree block
N_ROOT, N_DEPTH1, N_DEPTH2 = 16, N_BRANCH + N_TURNS, 4


class TreeLSTMExtractor(BaseFeaturesExtractor):
    """Child-sum TreeLSTM over the depth-2 tree of a monolithic observation, run bottom-up.

    Each node type (root, depth-1, depth-2) has its own input projection ``W_l x + b_l`` from its
    feature count to the ``4 * hidden_dim`` gate pre-activations (input ``i``, output ``o``, update
    ``u``, forget ``f``); the recurrent weights ``U_iou`` and ``U_f`` (``hidden_dim -> .``, no bias)
    are shared by all nodes. For a node ``j`` with existing children ``C(j)``::

        h~ = sum_{k in C(j)} h_k
        i, o = sigmoid(W_i x + U_i h~), sigmoid(W_o x + U_o h~);  u = tanh(W_u x + U_u h~)
        f_k = sigmoid(W_f x + U_f h_k)                     (one forget gate per child)
        c = i * u + sum_{k in C(j)} f_k * c_k;  h = o * tanh(c)

    A child whose ``exists`` flag is 0 is left out of both sums (by ``torch.where``, so nothing, not
    even inf/NaN, of it or of its subtree reaches its parent); leaves and nodes without existing
    children reduce to ``c = i * u``. The root's hidden state (``hidden_dim``) then goes through
    ``net_arch``. The whole batch is processed at once, level by level.

    :param observation_space: ``Box`` of shape ``(66,)`` (the monolithic view's space).
    :param hidden_dim: TreeLSTM state width.
    :param net_arch: widths of the dense layers after the root state; ``features_dim`` is the last one
        (or ``hidden_dim`` when empty).
    :param activation: activation of the dense layers (see :data:`~sb3_flatland.nets.common.ACTIVATIONS`).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        hidden_dim: int = 128,
        net_arch: Sequence[int] = (),
        activation: str = "relu",
    ) -> None:
        shape = getattr(observation_space, "shape", None)
        if not isinstance(observation_space, spaces.Box) or tuple(shape or ()) != (N_OBS,):
            raise InvalidNetConfigError(
                f"TreeLSTMExtractor needs a Box of shape ({N_OBS},) (the monolithic view), got shape {shape} "
                f"({observation_space!r})"
            )
        (hidden_dim,) = check_widths((hidden_dim,), "hidden_dim")
        net_arch = check_widths(net_arch)
        get_activation(activation)  # fail before building anything
        super().__init__(observation_space, features_dim=net_arch[-1] if net_arch else hidden_dim)
        self.hidden_dim = hidden_dim
        self.w_root = nn.Linear(N_ROOT, 4 * hidden_dim)
        self.w_depth1 = nn.Linear(N_DEPTH1, 4 * hidden_dim)
        self.w_depth2 = nn.Linear(N_DEPTH2, 4 * hidden_dim)
        self.u_iou = nn.Linear(hidden_dim, 3 * hidden_dim, bias=False)
        self.u_f = nn.Linear(hidden_dim, hidden_dim, bias=False)
        self.head = mlp(hidden_dim, net_arch, activation)

    def _cell(
        self,
        gates_x: torch.Tensor,
        child_h: Optional[torch.Tensor] = None,
        child_c: Optional[torch.Tensor] = None,
        child_mask: Optional[torch.Tensor] = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One child-sum TreeLSTM step for a batch of nodes.

        :param gates_x: ``(..., 4H)`` input projection of the nodes (``i, o, u, f`` blocks).
        :param child_h: ``(..., K, H)`` children's hidden states; ``None`` for leaves.
        :param child_c: ``(..., K, H)`` children's cell states.
        :param child_mask: ``(..., K)`` bool, True where the child exists.
        :return: ``(h, c)``, each ``(..., H)``.
        """
        x_iou, x_f = gates_x.split((3 * self.hidden_dim, self.hidden_dim), dim=-1)
        if child_h is None:
            iou = x_iou
        else:
            m = child_mask[..., None]  # (..., K, 1)
            zero = torch.zeros((), dtype=child_h.dtype, device=child_h.device)
            child_h = torch.where(m, child_h, zero)
            child_c = torch.where(m, child_c, zero)
            iou = x_iou + self.u_iou(child_h.sum(dim=-2))
        i, o, u = iou.chunk(3, dim=-1)
        c = torch.sigmoid(i) * torch.tanh(u)
        if child_h is not None:
            f = torch.sigmoid(x_f.unsqueeze(-2) + self.u_f(child_h))  # (..., K, H)
            c = c + torch.where(m, f * child_c, zero).sum(dim=-2)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """:param observations: ``(B, 66)`` float monolithic observations.

        :return: ``(B, features_dim)`` float features.
        """
        batch = observations.shape[0]
        x2 = observations[:, DEPTH2].reshape(batch, 2, 2, N_DEPTH2)  # [depth-1 parent, child]
        x1 = torch.cat([observations[:, DEPTH1].reshape(batch, 2, N_BRANCH),
                        observations[:, DEPTH1_TURN].reshape(batch, 2, N_TURNS)], dim=-1)
        x0 = torch.cat([observations[:, ROOT_TRAIN], observations[:, ROOT_STATE]], dim=-1)
        h2, c2 = self._cell(self.w_depth2(x2))  # leaves: (B, 2, 2, H)
        h1, c1 = self._cell(self.w_depth1(x1), h2, c2, x2[..., 0] > 0.5)  # (B, 2, H)
        h0, _ = self._cell(self.w_root(x0), h1, c1, x1[..., 0] > 0.5)  # (B, H)
        return self.head(h0)
