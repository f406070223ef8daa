"""The joint network: every train of a timestep decided in one forward pass, with attention across trains.

Input: the padded conflict graph of :mod:`sb3_flatland.observations.conflict_graph` (``nodes`` ``[B, S, F]``,
``node_mask`` ``[B, S]``, ``nbr_index`` / ``nbr_mask`` ``[B, S, K]``, ``nbr_attr`` ``[B, S, K, Fe]``).

- a per-train encoder (an MLP shared by all slots) gives ``h`` ``[B, S, D]``;
- ``n_rounds`` rounds, each: multi-head attention of every present train over every present train, with an
  additive per-head *edge bias* on the pairs joined in the conflict graph (a learned function of the edge
  features), then a *message* from each train's graph neighbours (an MLP of the neighbour's embedding and the edge
  features, averaged over the neighbours), then a feed-forward layer; pre-norm residual blocks throughout;
- a MADS head (Dispatch / Wait) and a MAPF head (Planned / Deviate / Stop), each one MLP shared by all slots,
  applied per slot; the slot's pending decision picks which head's logits it gets (:class:`PerTrainHeads`);
- a value head over the graph: the mean and the max of the present trains' embeddings.

With ``use_edges=False`` the rounds are plain attention over all present trains (no bias, no messages): the
probe's arm that asks whether the graph's edges add to attention alone.

Why a masked dense attention of our own rather than torch-geometric's ``TransformerConv`` / ``GATv2Conv``: SB3's
rollout buffer and our BC batches hold fixed-shape padded tensors, so a dense ``[B, heads, S, S]`` score with an
additive bias and a presence mask is one batched matrix product (S <= 80), where a sparse graph library would need
every batch re-packed into an edge list, and an extra compiled dependency on every install. The edge bias plays the
part of ``edge_dim`` in those layers; the neighbour message carries the edge features into the values.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_flatland.errors import InvalidNetConfigError
from sb3_flatland.nets.common import get_activation, masked_mean, mlp
from sb3_flatland.observations.conflict_graph import N_SLOT_ACTIONS

#: Node features the heads read besides the embedding: the pending-decision one-hot (dispatch, routing, none).
_KIND_FEATURES = 3
_NEG = -1e9


def _kind_offset(n_node_features: int) -> int:
    from sb3_flatland.observations.conflict_graph import N_NODE_FEATURES, NODE_FEATURES

    if n_node_features != N_NODE_FEATURES:
        raise InvalidNetConfigError(f"the joint network reads {N_NODE_FEATURES} node features, the space has {n_node_features}")
    return [n for n, _ in NODE_FEATURES].index("pending_dispatch")


class _Round(nn.Module):
    """One round of attention across trains (with the edge bias and neighbour messages when ``use_edges``)."""

    def __init__(self, dim: int, n_heads: int, n_edge: int, use_edges: bool, activation: str) -> None:
        super().__init__()
        if dim % n_heads:
            raise InvalidNetConfigError(f"embed_dim={dim} must be a multiple of n_heads={n_heads}")
        self.n_heads, self.use_edges = n_heads, use_edges
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        act = get_activation(activation)
        if use_edges:
            self.edge_bias = nn.Sequential(nn.Linear(n_edge, dim), act(), nn.Linear(dim, n_heads))
            self.norm2 = nn.LayerNorm(dim)
            self.message = nn.Sequential(nn.Linear(dim + n_edge, dim), act(), nn.Linear(dim, dim))
        self.norm3 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, 2 * dim), act(), nn.Linear(2 * dim, dim))

    def forward(self, h: torch.Tensor, present: torch.Tensor, nbr: torch.Tensor, nbr_mask: torch.Tensor,
                nbr_attr: torch.Tensor) -> torch.Tensor:
        B, S, D = h.shape
        H = self.n_heads
        q, k, v = self.qkv(self.norm1(h)).view(B, S, 3, H, D // H).permute(2, 0, 3, 1, 4)  # [B, H, S, D/H] each
        scores = q @ k.transpose(-1, -2) / (D // H) ** 0.5  # [B, H, S, S]
        eye = torch.eye(S, dtype=torch.bool, device=h.device)
        allowed = present[:, None, None, :] | eye  # a train always sees itself: no row is empty
        if self.use_edges:
            bias = self.edge_bias(nbr_attr) * nbr_mask[..., None]  # [B, S, K, H]
            dense = torch.zeros(B, S, S, H, dtype=h.dtype, device=h.device)
            dense.scatter_add_(2, nbr[..., None].expand(-1, -1, -1, H), bias)
            scores = scores + dense.permute(0, 3, 1, 2)
        scores = scores.masked_fill(~allowed, _NEG)
        att = torch.softmax(scores, dim=-1) @ v  # [B, H, S, D/H]
        h = h + self.out(att.transpose(1, 2).reshape(B, S, D))
        if self.use_edges:
            z = self.norm2(h)
            gathered = torch.gather(z, 1, nbr.reshape(B, -1, 1).expand(-1, -1, D)).view(B, S, -1, D)  # [B, S, K, D]
            msg = self.message(torch.cat([gathered, nbr_attr], dim=-1))
            h = h + masked_mean(msg, nbr_mask[..., None] > 0, dim=2)
        return h + self.ffn(self.norm3(h))


class JointGraphExtractor(BaseFeaturesExtractor):
    """Per-train embeddings after attention across trains, flattened for SB3.

    :param observation_space: the conflict-graph Dict space.
    :param embed_dim: embedding width D.
    :param n_heads: attention heads.
    :param n_rounds: attention rounds.
    :param use_edges: use the conflict graph's edges (edge bias and neighbour messages); False: attention only.
    :param activation: activation name.

    Output: float ``[B, S * (D + 4)]``: per slot its embedding, its pending-decision one-hot and its presence.
    """

    def __init__(self, observation_space: gym.spaces.Dict, embed_dim: int = 64, n_heads: int = 4, n_rounds: int = 2,
                 use_edges: bool = True, activation: str = "relu") -> None:
        spaces = observation_space.spaces
        n_slots, n_node = spaces["nodes"].shape
        n_edge = spaces["nbr_attr"].shape[-1]
        if n_rounds < 1 or embed_dim < 1 or n_heads < 1:
            raise InvalidNetConfigError(f"embed_dim, n_heads and n_rounds must be >= 1 (got {embed_dim}, {n_heads}, {n_rounds})")
        super().__init__(observation_space, features_dim=n_slots * (embed_dim + _KIND_FEATURES + 1))
        self.n_slots, self.embed_dim = n_slots, embed_dim
        self._kind = _kind_offset(n_node)
        self.encoder = mlp(n_node, [embed_dim, embed_dim], activation)
        self.rounds = nn.ModuleList(_Round(embed_dim, n_heads, n_edge, use_edges, activation) for _ in range(n_rounds))
        self.norm = nn.LayerNorm(embed_dim)

    def embed(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(embeddings ``[B, S, D]``, presence bool ``[B, S]``)."""
        nodes = obs["nodes"]
        present = obs["node_mask"] > 0.5
        nbr = obs["nbr_index"].long()
        nbr_mask = obs["nbr_mask"]
        nbr_attr = obs["nbr_attr"]
        h = self.encoder(nodes)
        for r in self.rounds:
            h = r(h, present, nbr, nbr_mask, nbr_attr)
        return self.norm(h), present

    def forward(self, obs: dict) -> torch.Tensor:
        h, present = self.embed(obs)
        kind = obs["nodes"][..., self._kind: self._kind + _KIND_FEATURES]
        return torch.cat([h, kind, present[..., None].to(h.dtype)], dim=-1).flatten(1)


class JointLatent(nn.Module):
    """SB3's ``mlp_extractor`` of the joint policy: the actor latent is the per-slot features as they are, the
    critic latent the mean and max over the present trains' embeddings through an MLP.

    :ivar latent_dim_pi: ``S * (D + 4)``; :ivar latent_dim_vf: ``value_dim``.
    """

    def __init__(self, n_slots: int, embed_dim: int, value_dim: int = 64, activation: str = "tanh") -> None:
        super().__init__()
        self.n_slots, self.embed_dim = n_slots, embed_dim
        self.latent_dim_pi = n_slots * (embed_dim + _KIND_FEATURES + 1)
        self.latent_dim_vf = value_dim
        self.value = mlp(2 * embed_dim, [value_dim], activation)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return features

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        x = features.view(features.shape[0], self.n_slots, -1)
        h, present = x[..., : self.embed_dim], x[..., -1:] > 0.5
        mean = masked_mean(h, present, dim=1)
        peak = torch.where(present, h, torch.full_like(h, _NEG)).amax(dim=1)
        peak = torch.where(present.any(dim=1), peak, torch.zeros_like(peak))
        return self.value(torch.cat([mean, peak], dim=-1))


class PerTrainHeads(nn.Module):
    """The action net applied per slot: ``[B, S * (D + 4)]`` -> logits ``[B, S * 3]``.

    A slot with a pending dispatch decision gets the MADS head's two logits (and a third that its mask always
    forbids); every other slot the MAPF head's three. Both heads are shared across slots, so a slot's logits depend
    on its own features (which attention has already mixed), never on its position.
    """

    def __init__(self, n_slots: int, embed_dim: int, hidden: int = 64, activation: str = "tanh") -> None:
        super().__init__()
        self.n_slots, self.embed_dim = n_slots, embed_dim
        act = get_activation(activation)
        self.mads = nn.Sequential(nn.Linear(embed_dim, hidden), act(), nn.Linear(hidden, 2))
        self.mapf = nn.Sequential(nn.Linear(embed_dim, hidden), act(), nn.Linear(hidden, 3))

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        x = latent.view(latent.shape[0], self.n_slots, -1)
        h, dispatch = x[..., : self.embed_dim], x[..., self.embed_dim: self.embed_dim + 1] > 0.5
        mads = nn.functional.pad(self.mads(h), (0, 1))
        return torch.where(dispatch, mads, self.mapf(h)).flatten(1)


def _policy_base():
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    return MaskableActorCriticPolicy


class JointPolicy(_policy_base()):
    """MaskablePPO's policy over the timestep view: :class:`JointGraphExtractor`, :class:`JointLatent` and
    :class:`PerTrainHeads` (the action net applied per train; trains are never flattened into one vector).

    :param embed_dim, n_heads, n_rounds, use_edges, activation: of :class:`JointGraphExtractor`.
    :param value_dim: width of the pooled value MLP.
    Other parameters: those of ``MaskableActorCriticPolicy``.
    """

    def __init__(self, observation_space, action_space, lr_schedule, embed_dim: int = 64, n_heads: int = 4,
                 n_rounds: int = 2, use_edges: bool = True, activation: str = "relu", value_dim: int = 64, **kwargs) -> None:
        self._joint = {"embed_dim": int(embed_dim), "n_heads": int(n_heads), "n_rounds": int(n_rounds),
                       "use_edges": bool(use_edges), "activation": activation, "value_dim": int(value_dim)}
        n_slots = observation_space.spaces["nodes"].shape[0]
        if (not isinstance(action_space, gym.spaces.MultiDiscrete) or len(action_space.nvec) != n_slots
                or (action_space.nvec != N_SLOT_ACTIONS).any()):
            raise InvalidNetConfigError(f"the joint policy needs MultiDiscrete([3] * {n_slots}), got {action_space}")
        kwargs["features_extractor_class"] = JointGraphExtractor
        kwargs["features_extractor_kwargs"] = {k: self._joint[k] for k in ("embed_dim", "n_heads", "n_rounds", "use_edges", "activation")}
        kwargs.setdefault("ortho_init", False)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build_mlp_extractor(self) -> None:
        n_slots = self.observation_space.spaces["nodes"].shape[0]
        self.mlp_extractor = JointLatent(n_slots, self._joint["embed_dim"], self._joint["value_dim"])

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        n_slots = self.observation_space.spaces["nodes"].shape[0]
        self.action_net = PerTrainHeads(n_slots, self._joint["embed_dim"])
        # The optimiser SB3 built holds the replaced head's parameters: build it again over the real ones.
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.pop("features_extractor_class", None)
        data.pop("features_extractor_kwargs", None)
        data.update(self._joint)
        return data

    def actor_modules(self) -> list:
        """What the action distribution depends on: the shared graph extractor and the per-train heads (a critic
        warm-up freezes them; the pooled value MLP and head train alone)."""
        return [self.features_extractor, self.action_net]

    def slot_logits(self, obs: dict) -> torch.Tensor:
        """float ``[B, S, 3]``: each slot's unmasked logits (one forward pass)."""
        features = self.extract_features(obs, self.pi_features_extractor)
        return self.action_net(self.mlp_extractor.forward_actor(features)).view(features.shape[0], -1, 3)
