"""SB3 training of the views: hyper-parameters from rl-zoo3-style YAML, runs in ``logs/{algo}/{view}_{run}/``.

A run folder holds ``config.yml`` (resolved hyper-parameters and arguments), ``command.txt``,
``checkpoints/`` (periodic), ``best_model.zip`` (best on the validation seeds), ``model.zip``
(final), ``tb/`` (TensorBoard) and the final evaluation (``evaluation.csv/.md/.png``).
"""

from __future__ import annotations

import inspect
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import yaml

from sb3_flatland.errors import InvalidSeedError, Sb3FlatlandError
from sb3_flatland.levels import validation_seeds
# The decision-set tag of a model lives beside the decision sets: controllers read it too, and never import training.
from sb3_flatland.sim.decision_sets import DECISION_SET_ATTR, LEGACY_DECISION_SET  # noqa: F401
from sb3_flatland.views import get_view

ALGOS = ("maskable_ppo", "ppo")
#: Validation seeds for the eval callback: disjoint from the test seeds 0-49 and the training stream (>= 1000).
VALIDATION_SEEDS = validation_seeds(10)


class ConfigError(Sb3FlatlandError, ValueError):
    """A hyper-parameter file or key that cannot be used."""


def algo_class(algo: str, credit: str = "global"):
    """The SB3 class of ``algo`` for a reward of ``credit`` (:class:`~sb3_flatland.sim.rewards.RewardConfig`): with
    ``"train"``, :class:`~sb3_flatland.training.train_credit.TrainCreditPPO` (advantages along each train's decisions).

    :raises ConfigError: for an unknown algo, or per-train credit with plain PPO.
    """
    if algo == "maskable_ppo":
        if credit == "train":
            from sb3_flatland.training.train_credit import TrainCreditPPO

            return TrainCreditPPO
        from sb3_contrib import MaskablePPO

        return MaskablePPO
    if algo == "ppo":
        if credit == "train":
            raise ConfigError("per-train credit (reward credit: train) trains with maskable_ppo, not ppo")
        from stable_baselines3 import PPO

        return PPO
    raise ConfigError(f"unknown algo {algo!r}; known: {', '.join(ALGOS)}")


def reward_credit(env_kwargs: dict) -> str:
    """The credit (``global`` or ``train``) of a view's ``env_kwargs``.

    :raises ConfigError: for reward weights the view would refuse.
    """
    from sb3_flatland.sim.rewards import RewardConfig

    try:
        return RewardConfig.from_dict(env_kwargs.get("reward")).credit
    except ValueError as e:
        raise ConfigError(f"env_kwargs reward: {e}") from None


def extractor_class(name: str):
    """Feature extractor by short name: ``mads``, ``mapf``, ``tree_lstm``, ``flatten`` (SB3's default)."""
    from stable_baselines3.common.torch_layers import FlattenExtractor

    from sb3_flatland.nets import MadsExtractor, MapfExtractor, TreeLSTMExtractor

    table = {"mads": MadsExtractor, "mapf": MapfExtractor, "tree_lstm": TreeLSTMExtractor, "flatten": FlattenExtractor}
    try:
        return table[name]
    except KeyError:
        raise ConfigError(f"unknown features_extractor {name!r}; known: {', '.join(table)}") from None


#: Keys of a view's YAML section that are not algorithm arguments.
META_KEYS = {"n_timesteps", "n_envs", "policy", "env_kwargs", "eval_freq", "eval_episodes", "checkpoint_freq", "action_prior",
             "critic_warmup", "warm_start"}


@dataclass
class Hyperparams:
    """A view's section of the YAML file, split into what goes where."""

    algo_kwargs: dict
    policy: str
    n_timesteps: int
    n_envs: int
    env_kwargs: dict
    eval_freq: int
    checkpoint_freq: int
    action_prior: Optional[list]
    raw: dict
    critic_warmup: int = 0
    warm_start: Optional[dict] = None
    eval_episodes: int = len(VALIDATION_SEEDS)


def load_hyperparams(path: Path | str, view: str, algo: str) -> Hyperparams:
    """Read ``path`` (rl-zoo3 layout: top-level keys are views) and validate the ``view`` section against ``algo``.

    :raises ConfigError: for a missing file or view, or a key the algorithm does not accept.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"hyper-parameter file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if view not in data:
        raise ConfigError(f"{path} has no section for view {view!r} (has: {', '.join(map(str, data))})")
    section = dict(data[view] or {})
    cls = algo_class(algo)
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env"}
    unknown = sorted(k for k in section if k not in accepted and k not in META_KEYS)
    if unknown:
        raise ConfigError(f"{path} [{view}]: {cls.__name__} does not know {', '.join(map(repr, unknown))}")
    algo_kwargs = {k: v for k, v in section.items() if k not in META_KEYS}
    for key in ("learning_rate", "clip_range"):
        if isinstance(algo_kwargs.get(key), str):
            algo_kwargs[key] = linear_schedule(algo_kwargs[key], f"{path} [{view}] {key}")
    pk = resolve_policy_kwargs(algo_kwargs.get("policy_kwargs"))
    if pk:
        algo_kwargs["policy_kwargs"] = pk
    return Hyperparams(
        algo_kwargs=algo_kwargs,
        policy=section.get("policy", get_view(view).policy),
        n_timesteps=int(float(section.get("n_timesteps", 100_000))),
        n_envs=int(section.get("n_envs", 1)),
        env_kwargs=dict(section.get("env_kwargs") or {}),
        eval_freq=int(section.get("eval_freq", 10_000)),
        checkpoint_freq=int(section.get("checkpoint_freq", 20_000)),
        action_prior=[float(x) for x in section["action_prior"]] if section.get("action_prior") is not None else None,
        raw=section,
        critic_warmup=int(float(section.get("critic_warmup", 0))),
        warm_start=dict(section["warm_start"]) if section.get("warm_start") else None,
        eval_episodes=_eval_episodes(section.get("eval_episodes", len(VALIDATION_SEEDS))),
    )


def _eval_episodes(n: Any) -> int:
    """The config's ``eval_episodes``: the number of validation seeds the eval callback plays.

    :raises ConfigError: for a number outside [1, 100].
    """
    try:
        return len(validation_seeds(int(n)))
    except InvalidSeedError:
        raise ConfigError(f"eval_episodes={n} must be between 1 and 100 (validation seeds 900-999)") from None


class LinearSchedule:
    """``lin_X`` of rl-zoo3: a value falling linearly from ``X`` at the start of a run to 0 at its end (SB3 calls it
    with the progress remaining, 1 -> 0). A class, not a closure, so that saved models can be loaded again."""

    def __init__(self, start: float) -> None:
        self.start = float(start)

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.start

    def __repr__(self) -> str:
        return f"lin_{self.start:g}"


def linear_schedule(text: str, where: str) -> LinearSchedule:
    """Parse ``lin_X`` (e.g. ``lin_1.0e-3``).

    :raises ConfigError: for any other string.
    """
    try:
        if not text.startswith("lin_"):
            raise ValueError
        return LinearSchedule(float(text[len("lin_"):]))
    except ValueError:
        raise ConfigError(f"{where}: {text!r} is neither a number nor a schedule lin_X (e.g. lin_1.0e-3)") from None


def resolve_policy_kwargs(policy_kwargs: Optional[dict]) -> dict:
    """``policy_kwargs`` of a YAML file with names resolved: ``features_extractor`` (a name of
    :func:`extractor_class`) becomes ``features_extractor_class``, a string ``activation_fn`` a torch module class."""
    pk = dict(policy_kwargs or {})
    if "features_extractor" in pk:
        pk["features_extractor_class"] = extractor_class(pk.pop("features_extractor"))
    if "activation_fn" in pk and isinstance(pk["activation_fn"], str):
        from sb3_flatland.nets.common import get_activation

        pk["activation_fn"] = get_activation(pk["activation_fn"])
    return pk


def apply_action_prior(model, prior: Optional[list]) -> None:
    """Add ``prior`` (one logit per action) to the bias of the policy's action head.

    With ``[2, 0, 0]`` on the routing view a fresh policy follows the planned path about 80% of the
    time instead of a third: it starts near the greedy router and explores stops and deviations
    from there, rather than starting by stopping every third train at every switch.

    :raises ConfigError: if the prior's length is not the number of actions.
    """
    if prior is None:
        return
    import torch

    bias = model.policy.action_net.bias
    if len(prior) != bias.shape[0]:
        raise ConfigError(f"action_prior {prior} needs {bias.shape[0]} values, one per action")
    with torch.no_grad():
        bias += torch.as_tensor(prior, dtype=bias.dtype, device=bias.device)


def resolve_policy(policy):
    """A policy name of a YAML file as SB3 takes it: ``JointPolicy`` (:mod:`sb3_flatland.nets.joint`) becomes its
    class; SB3's own names (``MlpPolicy``, ``MultiInputPolicy``) and classes pass through."""
    if policy == "JointPolicy":
        from sb3_flatland.nets.joint import JointPolicy

        return JointPolicy
    return policy


def actor_parameters(policy) -> list:
    """The parameters of an SB3 actor-critic policy that only the action distribution depends on (the policy
    branch of the MLP extractor, the action head and, when the extractor is not shared, the actor's extractor);
    a policy with ``actor_modules()`` (the joint policy) names its own."""
    if hasattr(policy, "actor_modules"):
        return [p for part in policy.actor_modules() for p in part.parameters()]
    parts = [policy.mlp_extractor.policy_net, policy.action_net]
    if not getattr(policy, "share_features_extractor", True):
        parts.append(policy.pi_features_extractor)
    return [p for part in parts for p in part.parameters()]


def critic_warmup_callback(timesteps: int):
    """An SB3 callback that trains only the critic for the first ``timesteps`` decisions of a run.

    A policy started from a clone (``--init``) acts well, but its value head has never been trained: the first
    advantages are noise, and full PPO updates on them pull the policy away from where it started. Until
    ``timesteps`` the actor's parameters (:func:`actor_parameters`) are frozen (Adam skips parameters without
    gradients), so the updates fit the critic to the clone's own returns; then both train.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class CriticWarmup(BaseCallback):
        def _set_actor(self, trainable: bool) -> None:
            for p in actor_parameters(self.model.policy):
                p.requires_grad_(trainable)

        def _on_training_start(self) -> None:
            self._set_actor(self.model.num_timesteps >= timesteps)

        def _on_rollout_end(self) -> None:
            # Called before the update of this rollout: the first update past the warm-up trains the actor too.
            if self.model.num_timesteps >= timesteps:
                self._set_actor(True)

        def _on_step(self) -> bool:
            return True

        def _on_training_end(self) -> None:
            self._set_actor(True)

    return CriticWarmup()


def tag_decision_set(model, decision_set: str) -> None:
    """Record in ``model`` (and so in every file it is saved to) the decision set it is trained under."""
    setattr(model, DECISION_SET_ATTR, decision_set)


def checkpoint_attribute(path: Path | str, name: str, default: Any = None) -> Any:
    """An attribute saved in a model's zip (the ``sb3_flatland_*`` tags among them), ``default`` if absent."""
    from stable_baselines3.common.save_util import load_from_zip_file

    data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    return (data or {}).get(name, default)


def checkpoint_decision_set(path: Path | str) -> str:
    """The decision set a saved model was trained under (:data:`LEGACY_DECISION_SET` for older files)."""
    return str(checkpoint_attribute(path, DECISION_SET_ATTR, LEGACY_DECISION_SET))


def check_checkpoint_decision_set(path: Path | str, decision_set: str) -> None:
    """Refuse to continue training a checkpoint under another decision set than its own.

    :raises ConfigError: naming both sets.
    """
    trained = checkpoint_decision_set(path)
    if trained != decision_set:
        raise ConfigError(
            f"{str(path)!r} was trained under decision set {trained!r}, not {decision_set!r}; "
            f"pass --decision-set {trained} to continue it"
        )


def next_run_dir(root: Path | str, algo: str, view: str) -> Path:
    """``root/algo/view_N`` with N one more than the largest existing run number."""
    base = Path(root) / algo
    base.mkdir(parents=True, exist_ok=True)
    runs = [int(m.group(1)) for p in base.iterdir() if (m := re.fullmatch(rf"{re.escape(view)}_(\d+)", p.name))]
    path = base / f"{view}_{max(runs, default=0) + 1}"
    path.mkdir()
    return path


def latest_checkpoint(run_dir: Path) -> Optional[Path]:
    """The checkpoint with the most timesteps in ``run_dir/checkpoints`` (None if there is none)."""
    ckpts = list((run_dir / "checkpoints").glob("model_*_steps.zip"))
    if not ckpts:
        return None
    return max(ckpts, key=lambda p: int(re.search(r"_(\d+)_steps", p.name).group(1)))


def restore_eval_history(callback, run_dir: Path | str) -> None:
    """Continue a run's validation log in an SB3 ``EvalCallback`` when the run is resumed.

    Without this, the resumed callback starts empty: it would overwrite ``evaluations.npz`` (losing
    the curve so far) and save its first evaluation as ``best_model.zip`` even when that is worse
    than the best one of the earlier session.
    """
    path = Path(run_dir) / "evaluations.npz"
    if not path.exists():
        return
    import numpy as np

    with np.load(path) as log:
        callback.evaluations_timesteps = [int(t) for t in log["timesteps"]]
        callback.evaluations_results = [list(r) for r in log["results"]]
        callback.evaluations_length = [list(n) for n in log["ep_lengths"]]
        if "successes" in log.files:
            callback.evaluations_successes = [list(x) for x in log["successes"]]
    if callback.evaluations_results:
        callback.best_mean_reward = float(max(np.mean(r) for r in callback.evaluations_results))


def dump_config(run_dir: Path, args: dict, hp: Hyperparams) -> None:
    def plain(v: Any):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, (int, float, str, bool)) or v is None:
            return v
        return getattr(v, "__name__", str(v))

    (run_dir / "config.yml").write_text(yaml.safe_dump({"args": plain(args), "hyperparams": plain(hp.raw)}, sort_keys=False))
