"""A behavioural clone saved by sb3_flatland.training.bc is an ordinary MaskablePPO model: it loads and fine-tunes."""

from __future__ import annotations

import pytest

#: Networks small enough for a test (the MADS extractor's own embed_dim/net_arch, then the policy's).
TINY = {
    "routing": ("MlpPolicy", {"net_arch": [8]}),
    "dispatch": ("MultiInputPolicy", {"features_extractor": "mads", "features_extractor_kwargs": {"embed_dim": 8, "net_arch": [8]},
                                      "net_arch": [8]}),
}


@pytest.mark.parametrize("layer", ["routing", "dispatch"])
def test_a_saved_clone_loads_with_maskable_ppo_and_fine_tunes(layer, tmp_path):
    import torch
    from sb3_contrib import MaskablePPO

    from sb3_flatland.envs import VIEW_CLASSES
    from sb3_flatland.levels import get_level
    from sb3_flatland.training.bc import BCConfig, behaviour_clone, new_model, save_model
    from sb3_flatland.training.sb3 import DECISION_SET_ATTR, checkpoint_decision_set
    from sb3_flatland.training.trajectories import EpisodeTask, collect_episode, load_dataset, write_shard

    arrays, meta = collect_episode(EpisodeTask(level=get_level(0), seed=0, record=(layer,)))
    write_shard(tmp_path / "data" / "L0_s0.npz", arrays, meta)
    clone = new_model(layer, *TINY[layer])
    behaviour_clone(clone, load_dataset([tmp_path / "data"], layer), BCConfig(epochs=2, val_fraction=0.0), progress=False)
    path = save_model(clone, tmp_path / f"{layer}.zip")
    assert checkpoint_decision_set(path) == "signals"

    # Small rollouts: learn(64) would otherwise collect the default 2048 decisions first.
    model = MaskablePPO.load(path, device="cpu", n_steps=64, batch_size=32)
    cloned = {k: v.detach().clone() for k, v in clone.policy.state_dict().items()}
    loaded = model.policy.state_dict()
    assert loaded.keys() == cloned.keys() and all(torch.equal(loaded[k], cloned[k]) for k in cloned)
    assert getattr(model, DECISION_SET_ATTR) == "signals"

    model.set_env(VIEW_CLASSES[layer](level=0))
    model.learn(64)
    assert model.num_timesteps == 64
    tuned = model.policy.state_dict()
    assert any(not torch.equal(tuned[k], cloned[k]) for k in cloned)  # PPO updated the cloned weights


def synthetic(n_episodes: int = 20, per_episode: int = 60, seed: int = 0):
    """A routing dataset whose expert stops exactly when feature 2 of row 0 exceeds 0.7 (else Planned); every
    fifth decision has Planned as its only allowed action."""
    import numpy as np

    from sb3_flatland.training.trajectories import Dataset

    rng = np.random.default_rng(seed)
    n = n_episodes * per_episode
    obs = rng.random((n, 3, 53), dtype=np.float32)
    labels = np.where(obs[:, 0, 2] > 0.7, 2, 0).astype(np.int64)
    mask = np.ones((n, 3), dtype=bool)
    mask[:, 1] = False
    only_planned = np.arange(n) % 5 == 0
    mask[only_planned, 2] = False
    labels[only_planned] = 0
    ep = np.repeat(np.arange(n_episodes), per_episode)
    zeros = np.zeros(n, dtype=np.int64)
    return Dataset("routing", "signals", obs, mask, labels, labels.copy(), zeros, zeros, np.ones(n, bool),
                   np.full(n, "0"), ep, ep)


def test_bc_drives_the_validation_loss_down_and_stops_early():
    from sb3_flatland.training.bc import BCConfig, behaviour_clone, new_model

    model = new_model("routing", "MlpPolicy", {"net_arch": [32]}, seed=0)
    result = behaviour_clone(model, synthetic(), BCConfig(epochs=200, batch_size=64, learning_rate=3e-3, patience=2,
                                                          val_fraction=0.2), progress=False)
    first, best = result.history[0], result.history[result.best_epoch - 1]
    assert best["val_loss"] < 0.5 * first["val_loss"]
    assert best["val_accuracy"] > 0.9
    assert result.stopped_early and len(result.history) < 200
    assert len(result.history) == result.best_epoch + 2  # patience 2 after the best epoch
    # The informative decisions only (4 in 5), whole episodes on either side: 4 of 20 episodes held out.
    assert (result.n_train, result.n_val) == (16 * 48, 4 * 48)
    # The best epoch's weights are the ones kept.
    from sb3_flatland.controllers.policy import PolicyController

    ds = synthetic(seed=1)
    pred = PolicyController(model).predict(ds.obs, ds.mask)
    assert (pred == ds.expert_action).mean() > 0.9


def test_class_weights_split_and_config_errors():
    import numpy as np

    from sb3_flatland.training.bc import BCConfig, BCConfigError, behaviour_clone, class_weights, new_model, split_by_episode

    labels = np.array([0] * 8 + [2] * 2)
    np.testing.assert_allclose(class_weights(labels, 3), [10 / 16, 1.0, 10 / 4])  # absent class 1: weight 1
    np.testing.assert_allclose(class_weights(np.array([0] * 99 + [1]), 2, cap=10.0), [100 / 198, 10.0])
    np.testing.assert_array_equal(class_weights(labels, 3, "none"), [1, 1, 1])
    ds = synthetic(n_episodes=10)
    train, val = split_by_episode(ds, 0.3, seed=4)
    assert set(ds.episode[train]).isdisjoint(ds.episode[val]) and len(set(ds.episode[val])) == 3
    assert len(train) + len(val) == len(ds)
    for bad, match in (({"epochs": 0}, "epochs"), ({"val_fraction": 1.0}, "val_fraction"), ({"class_weight": "x"}, "class_weight"),
                       ({"learning_rate": 0}, "learning_rate")):
        with pytest.raises(BCConfigError, match=match):
            BCConfig(**bad)
    with pytest.raises(BCConfigError, match="unknown bc setting"):
        BCConfig.from_dict({"epoch": 3})
    no_choice = synthetic(n_episodes=2)
    no_choice.mask[:, 2] = False
    with pytest.raises(BCConfigError, match="nothing to learn"):
        behaviour_clone(new_model("routing", "MlpPolicy", {"net_arch": [8]}), no_choice, progress=False)
    with pytest.raises(BCConfigError, match="dispatch, routing or timestep"):
        new_model("monolithic", "MlpPolicy")
