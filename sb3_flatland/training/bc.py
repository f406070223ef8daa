"""Behavioural cloning of an expert's decisions into an SB3 (MaskablePPO) policy.

The loss is the masked cross-entropy of the expert's action, computed through the policy's own
``evaluate_actions`` (so the clone is exactly the distribution MaskablePPO samples from and fine-tunes),
weighted per class so that the rare actions (Dispatch, Deviate, Stop) count. The validation split is by
episode (decisions of one episode are correlated), and training stops early when the validation loss has
not improved for ``patience`` epochs; the best epoch's weights are kept. Decisions with a single allowed
action carry no information (their masked log-probability is 0) and are dropped.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.training.trajectories import Dataset, TimestepDataset
from sb3_flatland.views import VIEWS

CLASS_WEIGHTINGS = ("balanced", "none")


class BCConfigError(Sb3FlatlandError, ValueError):
    """A behavioural-cloning setting that cannot be used."""


@dataclass
class BCConfig:
    """Behavioural-cloning settings (the ``bc`` block of ``zoo_configs/bc.yml``).

    :param epochs: maximum passes over the training split.
    :param batch_size: decisions per gradient step.
    :param learning_rate: Adam step size.
    :param val_fraction: share of the episodes held out for validation (0: no early stopping).
    :param patience: epochs without a lower validation loss before stopping.
    :param class_weight: ``"balanced"`` (weight of class c = n / (n_classes * n_c), capped) or ``"none"``.
    :param max_class_weight: cap of a balanced class weight.
    :param seed: seed of the split and the minibatch order.
    """

    epochs: int = 30
    batch_size: int = 256
    learning_rate: float = 1e-3
    val_fraction: float = 0.1
    patience: int = 3
    class_weight: str = "balanced"
    max_class_weight: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise BCConfigError(f"bc {name}={getattr(self, name)} must be >= 1")
        if not self.learning_rate > 0:
            raise BCConfigError(f"bc learning_rate={self.learning_rate} must be > 0")
        if not 0.0 <= self.val_fraction < 1.0:
            raise BCConfigError(f"bc val_fraction={self.val_fraction} must lie in [0, 1)")
        if self.patience < 1:
            raise BCConfigError(f"bc patience={self.patience} must be >= 1")
        if self.class_weight not in CLASS_WEIGHTINGS:
            raise BCConfigError(f"bc class_weight={self.class_weight!r}; known: {', '.join(CLASS_WEIGHTINGS)}")

    @classmethod
    def from_dict(cls, d: Optional[dict]) -> "BCConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d or {}) - known)
        if unknown:
            raise BCConfigError(f"unknown bc setting(s) {', '.join(map(repr, unknown))}; known: {', '.join(sorted(known))}")
        return cls(**(d or {}))


@dataclass
class BCResult:
    """What one :func:`behaviour_clone` call did.

    :ivar history: one dict per epoch: ``epoch``, ``train_loss``, ``val_loss``, ``val_accuracy`` and
        ``val_recall_A`` per action ``A`` (NaN where the split has no such label).
    """

    history: list = field(default_factory=list)
    best_epoch: int = 0
    stopped_early: bool = False
    n_train: int = 0
    n_val: int = 0
    wall_time_s: float = 0.0

    @property
    def samples_per_s(self) -> float:
        seen = self.n_train * len(self.history)
        return seen / self.wall_time_s if self.wall_time_s > 0 else float("nan")


def class_weights(labels: np.ndarray, n_actions: int, mode: str = "balanced", cap: float = 10.0) -> np.ndarray:
    """float32 ``[n_actions]``: per-class loss weights (``balanced``: inverse frequency, mean 1 over the samples
    before capping; absent classes get weight 1)."""
    if mode == "none":
        return np.ones(n_actions, dtype=np.float32)
    counts = np.bincount(labels, minlength=n_actions).astype(np.float64)
    present = counts > 0
    w = np.ones(n_actions)
    w[present] = counts.sum() / (present.sum() * counts[present])
    return np.minimum(w, cap).astype(np.float32)


def split_by_episode(dataset: Dataset, val_fraction: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) row indices, whole episodes on either side; at least one validation episode
    when ``val_fraction > 0`` and there are two episodes or more."""
    episodes = np.unique(dataset.episode)
    n_val = int(round(val_fraction * len(episodes)))
    if val_fraction > 0 and len(episodes) >= 2:
        n_val = min(max(n_val, 1), len(episodes) - 1)
    val_eps = np.random.default_rng(seed).permutation(episodes)[:n_val]
    is_val = np.isin(dataset.episode, val_eps)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def informative(dataset: Dataset) -> np.ndarray:
    """bool ``[n]``: decisions with more than one allowed action (the others teach nothing)."""
    return dataset.mask.sum(axis=1) > 1


def _to_tensors(policy, dataset: Dataset, index: np.ndarray):
    import torch

    obs = {k: v[index] for k, v in dataset.obs.items()} if isinstance(dataset.obs, dict) else dataset.obs[index]
    obs_t, _ = policy.obs_to_tensor(obs)
    device = policy.device
    return (obs_t, torch.as_tensor(dataset.expert_action[index], device=device),
            torch.as_tensor(dataset.mask[index], device=device))


def _slice(obs_t, idx):
    return {k: v[idx] for k, v in obs_t.items()} if isinstance(obs_t, dict) else obs_t[idx]


def behaviour_clone(model: Any, dataset: Dataset, config: BCConfig = BCConfig(), progress: bool = True) -> BCResult:
    """Fit ``model.policy`` (a MaskablePPO policy of the dataset's view) to the expert's actions, in place.

    :raises BCConfigError: for a dataset with no decision that has a choice, or a model of another action count.
    """
    if isinstance(dataset, TimestepDataset):
        return _clone_timesteps(model, dataset, config, progress)
    import torch

    policy = model.policy
    n_actions = int(model.action_space.n)
    if dataset.mask.shape[1] != n_actions:
        raise BCConfigError(f"the dataset's decisions have {dataset.mask.shape[1]} actions, the model {n_actions}")
    keep = np.flatnonzero(informative(dataset))
    if keep.size == 0:
        raise BCConfigError("the dataset holds no decision with more than one allowed action: nothing to learn")
    data = dataset.subset(keep)
    train_idx, val_idx = split_by_episode(data, config.val_fraction, config.seed)
    weights = torch.as_tensor(class_weights(data.expert_action[train_idx], n_actions, config.class_weight,
                                            config.max_class_weight), device=policy.device)
    tr = _to_tensors(policy, data, train_idx)
    va = _to_tensors(policy, data, val_idx) if len(val_idx) else None

    def loss_of(batch):
        obs, actions, masks = batch
        _, log_prob, _ = policy.evaluate_actions(obs, actions, action_masks=masks)
        w = weights[actions]
        return -(w * log_prob).sum() / w.sum()

    def train_loss(idx):
        idx = idx.to(policy.device)
        return loss_of((_slice(tr[0], idx), tr[1][idx], tr[2][idx]))

    result = BCResult(n_train=len(train_idx), n_val=len(val_idx))
    return _fit(policy, config, len(train_idx), train_loss, lambda: _validate(policy, va, n_actions, loss_of), va is not None,
                f"BC {dataset.layer}", progress, result)


def _fit(policy, config: BCConfig, n_train: int, train_loss: Callable, validate: Callable[[], dict], has_val: bool,
         desc: str, progress: bool, result: BCResult) -> BCResult:
    """The epochs both clones share: shuffled minibatches of the ``n_train`` training rows (``train_loss(index)``),
    Adam, ``validate()`` after each epoch, early stopping on the validation loss, and the weights of the best epoch
    kept (by validation loss; without a validation split, by training loss and with no early stop)."""
    import torch

    optimizer = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
    gen = torch.Generator().manual_seed(config.seed)
    best_loss, best_state, bad_epochs = math.inf, None, 0
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=config.epochs, desc=desc, unit="epoch")
    try:
        for epoch in range(1, config.epochs + 1):
            policy.set_training_mode(True)
            order = torch.randperm(n_train, generator=gen)
            total, n_batches = 0.0, 0
            for lo in range(0, len(order), config.batch_size):
                loss = train_loss(order[lo: lo + config.batch_size])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total += float(loss.detach())
                n_batches += 1
            row = {"epoch": epoch, "train_loss": total / max(n_batches, 1)}
            row.update(validate())
            result.history.append(row)
            if bar is not None:
                bar.set_postfix_str(f"train {row['train_loss']:.4f} val {row['val_loss']:.4f} acc {row['val_accuracy']:.3f}")
                bar.update(1)
            score = row["val_loss"] if has_val else row["train_loss"]
            if score < best_loss - 1e-6:
                best_loss, bad_epochs, result.best_epoch = score, 0, epoch
                best_state = {k: v.detach().clone() for k, v in policy.state_dict().items()}
            else:
                bad_epochs += 1
                if has_val and bad_epochs >= config.patience:
                    result.stopped_early = epoch < config.epochs
                    break
    finally:
        if bar is not None:
            bar.close()
    if best_state is not None:
        policy.load_state_dict(best_state)
    policy.set_training_mode(False)
    result.wall_time_s = time.perf_counter() - start
    return result


#: Classes of the timestep view's labels: (kind, action) as ``3 * kind + action`` (dispatch 0-1, routing 3-5).
TIMESTEP_CLASSES = {"dispatch": 0, "wait": 1, "planned": 3, "deviate": 4, "stop": 5}


def _clone_timesteps(model: Any, dataset: TimestepDataset, config: BCConfig, progress: bool) -> BCResult:
    """:func:`behaviour_clone` of a joint (timestep-view) model: the masked cross-entropy of every informative
    pending decision of a timestep, from the one forward pass over the timestep's graph, weighted per (kind, action)
    class. ``val_recall_C`` is reported per class of :data:`TIMESTEP_CLASSES`."""
    import torch

    policy = model.policy
    if not hasattr(policy, "slot_logits"):
        raise BCConfigError(f"the timestep view is learned by JointPolicy (sb3_flatland.nets.joint), not {type(policy).__name__}")
    n_slots = int(model.observation_space["nodes"].shape[0])
    if dataset.n_slots != n_slots:
        raise BCConfigError(f"the dataset has {dataset.n_slots} train slots, the model {n_slots}")
    info = dataset.informative()
    if not info.any():
        raise BCConfigError("the dataset holds no decision with more than one allowed action: nothing to learn")
    train_idx, val_idx = split_by_episode(dataset, config.val_fraction, config.seed)
    cls = 3 * np.minimum(dataset.kind, 1) + dataset.expert_action
    weights_np = class_weights(cls[train_idx][info[train_idx]], 6, config.class_weight, config.max_class_weight)
    weights = torch.as_tensor(weights_np, device=policy.device)

    def tensors(index):
        obs_t, _ = policy.obs_to_tensor({k: v[index] for k, v in dataset.obs.items()})
        return (obs_t, torch.as_tensor(cls[index], device=policy.device), torch.as_tensor(dataset.mask[index], device=policy.device),
                torch.as_tensor(info[index], device=policy.device), torch.as_tensor(dataset.expert_action[index], device=policy.device))

    tr = tensors(train_idx)
    va = tensors(val_idx) if len(val_idx) else None

    def loss_of(batch):
        obs, c, mask, inf, label = batch
        logits = policy.slot_logits(obs).masked_fill(~mask, -1e8)
        nll = -torch.log_softmax(logits, dim=-1).gather(-1, label[..., None])[..., 0]
        w = weights[c] * inf
        return (w * nll).sum() / w.sum().clamp(min=1e-8), logits

    sl = lambda batch, idx: (_slice(batch[0], idx), *(t[idx] for t in batch[1:]))  # noqa: E731

    def validate() -> dict:
        row = {"val_loss": float("nan"), "val_accuracy": float("nan")}
        row.update({f"val_recall_{name}": float("nan") for name in TIMESTEP_CLASSES})
        if va is None:
            return row
        policy.set_training_mode(False)
        losses, hits, weights_sum = 0.0, [], 0.0
        with torch.no_grad():
            for lo in range(0, len(val_idx), 256):
                b = sl(va, slice(lo, lo + 256))
                loss, logits = loss_of(b)
                w = float((weights[b[1]] * b[3]).sum())
                losses += float(loss) * w
                weights_sum += w
                sel = b[3]
                hits.append(torch.stack([b[1][sel], (logits.argmax(-1) == b[4])[sel].long()], dim=1))
        h = torch.cat(hits).cpu().numpy()
        row["val_loss"] = losses / max(weights_sum, 1e-8)
        row["val_accuracy"] = float(h[:, 1].mean())
        for name, c in TIMESTEP_CLASSES.items():
            sel = h[:, 0] == c
            row[f"val_recall_{name}"] = float(h[sel, 1].mean()) if sel.any() else float("nan")
        return row

    result = BCResult(n_train=int(info[train_idx].sum()), n_val=int(info[val_idx].sum()))
    return _fit(policy, config, len(train_idx), lambda idx: loss_of(sl(tr, idx))[0], validate, va is not None,
                "BC timestep", progress, result)


def _validate(policy, va, n_actions: int, loss_of) -> dict:
    import torch

    out = {"val_loss": float("nan"), "val_accuracy": float("nan")}
    out.update({f"val_recall_{a}": float("nan") for a in range(n_actions)})
    if va is None:
        return out
    policy.set_training_mode(False)
    obs, actions, masks = va
    losses, preds = [], []
    with torch.no_grad():
        for lo in range(0, len(actions), 4096):
            sl = slice(lo, lo + 4096)
            batch = (_slice(obs, sl), actions[sl], masks[sl])
            losses.append(float(loss_of(batch)) * len(batch[1]))
            dist = policy.get_distribution(batch[0], action_masks=batch[2].cpu().numpy())
            preds.append(dist.distribution.probs.argmax(dim=1))
    pred = torch.cat(preds).cpu().numpy()
    truth = actions.cpu().numpy()
    out["val_loss"] = sum(losses) / len(truth)
    out["val_accuracy"] = float((pred == truth).mean())
    for a in range(n_actions):
        sel = truth == a
        out[f"val_recall_{a}"] = float((pred[sel] == a).mean()) if sel.any() else float("nan")
    return out


def new_model(view: str, policy: str, policy_kwargs: Optional[dict] = None, decision_set: str = "signals",
              seed: int = 0, device: str = "cpu", mapf_layout: str = "paper"):
    """A fresh MaskablePPO model of ``view`` (``dispatch`` or ``routing``) to clone into, tagged with its decision set
    and (routing) its MAPF observation layout.

    ``policy_kwargs`` are as in the zoo configs (``features_extractor`` and ``activation_fn`` by name).
    """
    from sb3_contrib import MaskablePPO

    from sb3_flatland.training.sb3 import resolve_policy, resolve_policy_kwargs, tag_decision_set

    spec = VIEWS.get(view)
    if spec is None or not spec.clonable:
        *first, last = [v.name for v in VIEWS.values() if v.clonable]
        raise BCConfigError(f"behavioural cloning trains the {', '.join(first)} or {last} view, not {view!r}")
    extra = {"mapf_layout": mapf_layout} if spec.takes_mapf_layout else {}
    pk = resolve_policy_kwargs(policy_kwargs)
    if not spec.per_decision:  # one graph of a fixed number of train slots per timestep
        from sb3_flatland.observations.conflict_graph import DEFAULT_SLOTS

        extra["n_slots"] = int(pk.pop("n_slots", DEFAULT_SLOTS))
    env = spec.env_class()(level=0, decision_set=decision_set, **extra)
    model = MaskablePPO(resolve_policy(policy), env, policy_kwargs=pk, seed=seed, device=device, verbose=0)
    tag_decision_set(model, decision_set)
    if spec.takes_mapf_layout:
        from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR

        setattr(model, MAPF_LAYOUT_ATTR, mapf_layout)
    return model


def save_model(model: Any, path: Path | str) -> Path:
    """Save a cloned model where ``MaskablePPO.load`` (and ``--partner`` / ``--init``) read it; no env is stored."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return path if path.suffix == ".zip" else path.with_suffix(".zip")
