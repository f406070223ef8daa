"""TreeLSTMExtractor: shapes, config validation, masking of missing branches, MaskablePPO on the monolithic view."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from sb3_contrib import MaskablePPO

from sb3_flatland.envs import MonolithicView
from sb3_flatland.errors import InvalidNetConfigError
from sb3_flatland.nets import TreeLSTMExtractor
from sb3_flatland.training.sb3 import extractor_class

PLANNED_EXISTS, ALT_EXISTS = 9, 23
# Non-exists features of each depth-1 node: its tree block and the one-hot of its Flatland action.
PLANNED_BRANCH, ALT_BRANCH = list(range(10, 23)) + [60, 61, 62], list(range(24, 37)) + [63, 64, 65]
PLANNED_SUBTREE, ALT_SUBTREE = list(range(37, 45)), list(range(45, 53))  # their depth-2 nodes
DEPTH2_EXISTS = (37, 41, 45, 49)


def space() -> gym.spaces.Box:
    return gym.spaces.Box(low=-1.0, high=1.0, shape=(66,), dtype=np.float32)


def random_obs(batch: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(batch, 66, generator=g) * 2 - 1
    for idx in (PLANNED_EXISTS, ALT_EXISTS, *DEPTH2_EXISTS):
        obs[:, idx] = 1.0
    obs[:, 53:] = 0.0
    rows = torch.arange(batch)
    obs[rows, 53 + torch.randint(0, 7, (batch,), generator=g)] = 1.0
    obs[rows, 60 + torch.randint(0, 3, (batch,), generator=g)] = 1.0  # planned branch: LEFT/FORWARD/RIGHT
    obs[rows, 63 + torch.randint(0, 3, (batch,), generator=g)] = 1.0  # alternative branch
    return obs


def test_default_shapes_and_param_count():
    net = TreeLSTMExtractor(space())
    assert net.features_dim == 128
    assert net(random_obs(5)).shape == (5, 128)
    h = 128
    expected = (16 + 17 + 4) * 4 * h + 3 * 4 * h + h * 3 * h + h * h
    assert sum(p.numel() for p in net.parameters()) == expected


def test_net_arch_sets_features_dim():
    net = TreeLSTMExtractor(space(), hidden_dim=8, net_arch=(32, 16), activation="tanh")
    out = net(random_obs(3))
    assert net.features_dim == 16 and out.shape == (3, 16)
    assert isinstance(net.head[-1], torch.nn.Tanh)


@pytest.mark.parametrize("shape", [(53,), (60,), (3, 53), (1, 66)])
def test_rejects_bad_space_shape(shape):
    with pytest.raises(InvalidNetConfigError, match=r"\(66,\)"):
        TreeLSTMExtractor(gym.spaces.Box(low=0, high=1, shape=shape, dtype=np.float32))


def test_rejects_non_box_and_bad_config():
    with pytest.raises(InvalidNetConfigError):
        TreeLSTMExtractor(gym.spaces.Discrete(60))
    with pytest.raises(InvalidNetConfigError, match="hidden_dim"):
        TreeLSTMExtractor(space(), hidden_dim=0)
    with pytest.raises(InvalidNetConfigError, match="net_arch"):
        TreeLSTMExtractor(space(), net_arch=(8, -1))
    with pytest.raises(InvalidNetConfigError, match="activation"):
        TreeLSTMExtractor(space(), activation="nope")


def test_registered_by_short_name():
    assert extractor_class("tree_lstm") is TreeLSTMExtractor


@pytest.mark.parametrize(
    "exists_idx, changed",
    [
        (ALT_EXISTS, ALT_BRANCH + ALT_SUBTREE),
        (PLANNED_EXISTS, PLANNED_BRANCH + PLANNED_SUBTREE),
        (37, [38, 39, 40]),
        (49, [50, 51, 52]),
    ],
    ids=["alt-branch", "planned-branch", "planned-planned", "alt-alt"],
)
def test_missing_node_does_not_influence_output(exists_idx, changed):
    torch.manual_seed(0)
    net = TreeLSTMExtractor(space(), hidden_dim=16, net_arch=(8,)).eval()
    obs = random_obs(6)
    obs[:, exists_idx] = 0.0
    other = obs.clone()
    other[:, changed] = torch.randn(6, len(changed)) * 100
    other[0, changed] = float("nan")  # not even NaN in a missing node leaks through
    with torch.no_grad():
        assert torch.equal(net(obs), net(other))
    # ... while the same change does matter when the node exists
    obs[:, exists_idx] = 1.0
    other[:, exists_idx] = 1.0
    other[0, changed] = 5.0
    with torch.no_grad():
        assert not torch.allclose(net(obs), net(other))


def test_depth2_children_matter_when_present():
    net = TreeLSTMExtractor(space(), hidden_dim=16).eval()
    obs = random_obs(4)
    other = obs.clone()
    other[:, 50:53] += 0.5
    with torch.no_grad():
        assert not torch.allclose(net(obs), net(other))


def test_all_missing_is_finite_with_finite_grads():
    net = TreeLSTMExtractor(space(), hidden_dim=16, net_arch=(8,))
    obs = torch.zeros(4, 66)
    obs[1] = random_obs(1, seed=3)[0]
    obs[1, [PLANNED_EXISTS, ALT_EXISTS, *DEPTH2_EXISTS]] = 0.0
    obs[2, 53 + 6] = 1.0  # an arrived train: all-zero tree, DONE state
    obs[3] = random_obs(1, seed=4)[0]  # a full tree next to them in the batch
    obs.requires_grad_(True)
    out = net(obs)
    assert torch.isfinite(out).all()
    out.pow(2).sum().backward()
    assert torch.isfinite(obs.grad).all()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert net.w_depth2.weight.grad.abs().sum() > 0  # the full tree reaches the leaves' weights


def test_batched_equals_one_by_one():
    net = TreeLSTMExtractor(space(), hidden_dim=16).eval()
    obs = random_obs(7)
    obs[2, ALT_EXISTS] = 0.0
    obs[4, 41] = 0.0
    with torch.no_grad():
        batched = net(obs)
        single = torch.cat([net(obs[i : i + 1]) for i in range(7)])
    torch.testing.assert_close(batched, single)


def test_maskable_ppo_on_monolithic_view_learns_saves_and_reloads(tmp_path):
    env = MonolithicView(level=0)
    model = MaskablePPO(
        "MlpPolicy",
        env,
        n_steps=128,
        batch_size=64,
        n_epochs=1,
        policy_kwargs=dict(features_extractor_class=TreeLSTMExtractor, features_extractor_kwargs=dict(hidden_dim=16)),
        seed=0,
    )
    assert isinstance(model.policy.features_extractor, TreeLSTMExtractor)
    model.learn(256)

    probe = MonolithicView(level=0)
    obs, _ = probe.reset(seed=1)
    samples = []
    for _ in range(8):
        mask = probe.action_masks()
        samples.append((obs, mask))
        action = int(np.flatnonzero(mask)[0])
        obs, _, terminated, truncated, _ = probe.step(action)
        if terminated or truncated:
            obs, _ = probe.reset(seed=2)
    before = [int(model.predict(o, deterministic=True, action_masks=m)[0]) for o, m in samples]
    assert all(m[a] for a, (_, m) in zip(before, samples))

    model.save(tmp_path / "model.zip")
    loaded = MaskablePPO.load(tmp_path / "model.zip")
    assert isinstance(loaded.policy.features_extractor, TreeLSTMExtractor)
    after = [int(loaded.predict(o, deterministic=True, action_masks=m)[0]) for o, m in samples]
    assert after == before
    for p, q in zip(model.policy.parameters(), loaded.policy.parameters()):
        assert torch.equal(p, q)
