"""Feature extractors: activations/MLP helpers, MADS masked pooling, MAPF attention masking, MaskablePPO use."""

from __future__ import annotations

import re
import numpy as np
import pytest
import torch
from gymnasium import Env, spaces
from sb3_contrib import MaskablePPO
from torch import nn

from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.nets import ACTIVATIONS, MadsExtractor, MapfExtractor, get_activation, masked_mean, mlp

N_SLOTS, K = 4, 2
N_ROWS, N_FEATURES = 3, 53
SMALL_MADS = dict(embed_dim=16, net_arch=(16,))
SMALL_MAPF = dict(embed_dim=16, n_heads=2, net_arch=(16,))


def mads_space(n_slots: int = N_SLOTS, k: int = K) -> spaces.Dict:
    return spaces.Dict(
        {
            "global": spaces.Box(-1.0, 1.0, (5,), np.float32),
            "conflicts": spaces.Box(-1.0, 1.0, (n_slots, k, 3), np.float32),
            "active_mask": spaces.Box(0.0, 1.0, (n_slots,), np.float32),
        }
    )


def mapf_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (N_ROWS, N_FEATURES), np.float32)


def _linear(n_in: int, n_out: int) -> int:
    """Parameters of a linear layer with bias."""
    return n_in * n_out + n_out


def mads_obs(batch: int, mask: list[list[float]], seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "global": torch.randn(batch, 5, generator=g),
        "conflicts": torch.randn(batch, N_SLOTS, K, 3, generator=g),
        "active_mask": torch.tensor(mask, dtype=torch.float32),
    }


def mapf_obs(batch: int, presence: list[list[float]], seed: int = 0) -> torch.Tensor:
    obs = torch.randn(batch, N_ROWS, N_FEATURES, generator=torch.Generator().manual_seed(seed))
    obs[..., 0] = torch.tensor(presence)
    return obs


# --- common -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, cls",
    [("relu", nn.ReLU), ("tanh", nn.Tanh), ("elu", nn.ELU), ("leaky_relu", nn.LeakyReLU), ("gelu", nn.GELU), ("silu", nn.SiLU)],
)
def test_get_activation_by_name(name, cls):
    assert get_activation(name) is cls


def test_unknown_activation_names_it_and_lists_known():
    with pytest.raises(ValueError) as info:
        get_activation("swish")
    message = str(info.value)
    assert "'swish'" in message and all(name in message for name in ACTIVATIONS)
    assert isinstance(info.value, Sb3FlatlandError)


def test_mlp_layers_and_shapes():
    net = mlp(7, [5, 3], "elu")
    assert [type(m) for m in net] == [nn.Linear, nn.ELU, nn.Linear, nn.ELU]
    assert (net[0].in_features, net[0].out_features, net[2].out_features) == (7, 5, 3)
    assert net(torch.zeros(4, 7)).shape == (4, 3)
    assert len(mlp(7, [], "relu")) == 0


@pytest.mark.parametrize("widths", [[0], [4, -1], [2.5], [True]])
def test_mlp_rejects_bad_widths(widths):
    with pytest.raises(ValueError, match="net_arch"):
        mlp(3, widths, "relu")


def test_masked_mean_exact_values():
    x = torch.tensor([[1.0, 2.0, 4.0], [float("nan"), 3.0, float("inf")]])
    mask = torch.tensor([[True, False, True], [False, True, False]])
    assert torch.equal(masked_mean(x, mask, dim=1), torch.tensor([2.5, 3.0]))
    # Nothing present: zeros, not 0/0.
    assert torch.equal(masked_mean(x, torch.zeros_like(mask), dim=1), torch.tensor([0.0, 0.0]))


# --- MADS ---------------------------------------------------------------------------------------------


def test_mads_shapes_and_dims_read_from_space():
    torch.manual_seed(0)
    ext = MadsExtractor(mads_space(n_slots=6, k=3), embed_dim=8, net_arch=(12, 10))
    assert ext.features_dim == 10 and (ext.n_slots, ext.k) == (6, 3)
    assert ext.head[0].in_features == (3 + 1) * 8
    obs = {"global": torch.zeros(2, 5), "conflicts": torch.zeros(2, 6, 3, 3), "active_mask": torch.ones(2, 6)}
    assert ext(obs).shape == (2, 10)
    assert isinstance(ext.global_embed[1], nn.Tanh)  # paper default


def test_mads_default_sizes():
    ext = MadsExtractor(mads_space(n_slots=80, k=2))
    assert ext.features_dim == 128
    # Derived from the architecture: embeddings of the 5 globals and the 3 conflict features to d = 128, then a head
    # over the global and k = 2 pooled conflict embeddings, (k + 1) d -> 256 -> 128 (a linear i -> o has i o + o).
    d, k = 128, 2
    assert sum(p.numel() for p in ext.parameters()) == _linear(5, d) + _linear(3, d) + _linear((k + 1) * d, 256) + _linear(256, 128)


def test_mads_all_slots_masked_is_finite_and_ignores_conflicts():
    torch.manual_seed(0)
    ext = MadsExtractor(mads_space(), **SMALL_MADS)
    obs = mads_obs(2, [[0.0] * N_SLOTS] * 2)
    out = ext(obs)
    assert torch.isfinite(out).all()
    obs["conflicts"] = torch.full_like(obs["conflicts"], 1e6)
    assert torch.equal(ext(obs), out)


def test_mads_masked_slots_do_not_influence_output():
    torch.manual_seed(0)
    ext = MadsExtractor(mads_space(), **SMALL_MADS)
    obs = mads_obs(2, [[1.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    out = ext(obs)
    changed = {key: value.clone() for key, value in obs.items()}
    changed["conflicts"][0, [1, 3]] = 123.0
    changed["conflicts"][1, :3] = -7.5
    assert torch.equal(ext(changed), out)
    # ...whereas an active slot does.
    changed["conflicts"][0, 0] += 1.0
    assert not torch.allclose(ext(changed)[0], out[0])
    assert torch.equal(ext(changed)[1], out[1])


def test_mads_pools_by_mean_over_active_slots():
    """Slot order does not matter, and two copies of one train pool like that train alone."""
    torch.manual_seed(0)
    ext = MadsExtractor(mads_space(), **SMALL_MADS)
    obs = mads_obs(1, [[1.0, 1.0, 0.0, 0.0]])
    out = ext(obs)
    permuted = {**obs, "conflicts": obs["conflicts"][:, [2, 1, 0, 3]], "active_mask": obs["active_mask"][:, [2, 1, 0, 3]]}
    assert torch.allclose(ext(permuted), out, atol=1e-6)
    dup = obs["conflicts"].clone()
    dup[:, 1] = dup[:, 0]
    single = ext({**obs, "active_mask": torch.tensor([[1.0, 0.0, 0.0, 0.0]])})
    assert torch.allclose(ext({**obs, "conflicts": dup}), single, atol=1e-6)


def test_mads_rejects_bad_space():
    with pytest.raises(ValueError, match="active_mask"):
        MadsExtractor(spaces.Dict({"global": mads_space()["global"], "conflicts": mads_space()["conflicts"]}))
    bad = mads_space()
    bad.spaces["active_mask"] = spaces.Box(0.0, 1.0, (N_SLOTS + 1,), np.float32)
    with pytest.raises(ValueError, match=r"active_mask \(5,\)"):
        MadsExtractor(bad)
    with pytest.raises(ValueError, match="'mish'"):
        MadsExtractor(mads_space(), activation="mish")


# --- MAPF ---------------------------------------------------------------------------------------------


def test_mapf_default_sizes():
    ext = MapfExtractor(mapf_space())
    assert ext.features_dim == 128
    assert ext.head[0].in_features == 1536
    assert ext.attention.self_attn.num_heads == 16 and ext.attention.linear1.out_features == 1024
    assert ext.dropout.p == 0.1
    # Derived: the row embedding 53 -> d = 512, one encoder layer (q/k/v and output projections, the d -> 1024 -> d
    # feed-forward, two layer norms of 2 d each), then the head over the 3 rows, 3 d -> 512 -> 256 -> 128.
    d, ff = 512, 1024
    encoder = _linear(d, 3 * d) + _linear(d, d) + _linear(d, ff) + _linear(ff, d) + 2 * 2 * d
    head = _linear(N_ROWS * d, 512) + _linear(512, 256) + _linear(256, 128)
    assert sum(p.numel() for p in ext.parameters()) == _linear(N_FEATURES, d) + encoder + head


def test_mapf_output_shape():
    torch.manual_seed(0)
    ext = MapfExtractor(mapf_space(), embed_dim=8, n_heads=2, ff_dim=4, net_arch=(12, 6))
    assert ext.features_dim == 6 and ext.attention.linear1.out_features == 4
    assert ext(mapf_obs(5, [[1.0, 1.0, 0.0]] * 5)).shape == (5, 6)


def test_mapf_eval_deterministic_train_uses_dropout():
    torch.manual_seed(0)
    ext = MapfExtractor(mapf_space(), **SMALL_MAPF)
    obs = mapf_obs(4, [[1.0, 1.0, 1.0]] * 4)
    ext.eval()
    with torch.no_grad():
        assert torch.equal(ext(obs), ext(obs))
    ext.train()
    assert not torch.equal(ext(obs), ext(obs))


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_mapf_absent_rows_do_not_influence_output(mode):
    torch.manual_seed(0)
    ext = MapfExtractor(mapf_space(), **SMALL_MAPF, dropout=0.0 if mode == "train" else 0.1)
    getattr(ext, mode)()
    obs = mapf_obs(3, [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    changed = obs.clone()
    changed[:, 2, 1:] = 55.0  # row 2 is absent everywhere
    changed[0, 1, 1:] = -3.0  # row 1 is absent in sample 0
    with torch.no_grad():
        out = ext(obs)
        assert torch.equal(ext(changed), out)
        # A present row's values do matter.
        changed[1, 1, 1:] = -3.0
        assert not torch.allclose(ext(changed)[1], out[1])


def test_mapf_all_rows_absent_is_finite_with_finite_grads():
    torch.manual_seed(0)
    ext = MapfExtractor(mapf_space(), **SMALL_MAPF)
    obs = torch.cat([torch.zeros(1, N_ROWS, N_FEATURES), mapf_obs(1, [[0.0, 0.0, 0.0]]), mapf_obs(1, [[1.0, 0.0, 1.0]])])
    out = ext(obs)
    assert torch.isfinite(out).all()
    out.pow(2).sum().backward()
    grads = [p.grad for p in ext.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert ext.embed.weight.grad.abs().sum() > 0
    # All-absent samples see only the dense stack's biases: both get the same output.
    assert torch.equal(out[0], out[1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(embed_dim=30, n_heads=4), r"embed_dim \(30\).*n_heads \(4\)"),
        (dict(dropout=1.0), "dropout"),
        (dict(activation="sigmoid"), "'sigmoid'"),
    ],
)
def test_mapf_rejects_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MapfExtractor(mapf_space(), **kwargs)


@pytest.mark.parametrize("shape", [(159,), (3, 53, 1), (3, 0)])
def test_mapf_rejects_bad_space_shape(shape):
    with pytest.raises(ValueError, match=re.escape(f"shape {shape}")):
        MapfExtractor(spaces.Box(-1.0, 1.0, shape, np.float32))


# --- MaskablePPO --------------------------------------------------------------------------------------


class RandomMaskedEnv(Env):
    """Random observations from ``observation_space``; every action but the last may be masked off."""

    def __init__(self, observation_space: spaces.Space, n_actions: int, episode_len: int = 16) -> None:
        self.observation_space = observation_space
        self.action_space = spaces.Discrete(n_actions)
        self.episode_len = episode_len
        self._t = 0
        self._mask = np.ones(n_actions, dtype=bool)

    def _observe(self):
        self._mask = self.np_random.random(self.action_space.n) < 0.5
        self._mask[-1] = True  # at least one legal action
        return self.observation_space.sample()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self._t = 0
        return self._observe(), {}

    def step(self, action):
        assert self._mask[action], "MaskablePPO chose a masked action"
        self._t += 1
        reward = float(action == 0)
        return self._observe(), reward, self._t >= self.episode_len, False, {}

    def action_masks(self) -> np.ndarray:
        return self._mask.copy()


@pytest.mark.parametrize(
    "policy, space, n_actions, extractor, kwargs",
    [
        ("MultiInputPolicy", mads_space(), 2, MadsExtractor, SMALL_MADS),
        ("MlpPolicy", mapf_space(), 3, MapfExtractor, SMALL_MAPF),
    ],
    ids=["mads", "mapf"],
)
def test_maskable_ppo_learns_saves_and_reloads(tmp_path, policy, space, n_actions, extractor, kwargs):
    env = RandomMaskedEnv(space, n_actions)
    model = MaskablePPO(
        policy,
        env,
        n_steps=64,
        batch_size=32,
        n_epochs=2,
        policy_kwargs=dict(features_extractor_class=extractor, features_extractor_kwargs=kwargs),
        seed=0,
    )
    assert isinstance(model.policy.features_extractor, extractor)
    model.learn(128)

    probe = RandomMaskedEnv(space, n_actions)
    probe.reset(seed=1)
    samples = [(probe._observe(), probe.action_masks()) for _ in range(8)]
    before = [model.predict(obs, deterministic=True, action_masks=mask)[0] for obs, mask in samples]
    assert all(mask[action] for action, (_, mask) in zip(before, samples))

    model.save(tmp_path / "model.zip")
    loaded = MaskablePPO.load(tmp_path / "model.zip")
    assert isinstance(loaded.policy.features_extractor, extractor)
    after = [loaded.predict(obs, deterministic=True, action_masks=mask)[0] for obs, mask in samples]
    assert [int(a) for a in after] == [int(b) for b in before]
    for p, q in zip(model.policy.parameters(), loaded.policy.parameters()):
        assert torch.equal(p, q)
