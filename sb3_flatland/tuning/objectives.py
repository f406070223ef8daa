"""What a trial does and how it is scored.

- :class:`BCObjective` (``mads``, ``mapf``): clone a fresh network of the trial's activation and width on a fixed
  dataset of ``pp_decisions`` trajectories (collected once, reused by every trial), then score it by its success
  rate on validation seeds (900+, never the test seeds 0-49). The BC validation loss and accuracy are kept as
  trial attributes (``val_loss``, ``val_accuracy``).
- :class:`PPOObjective` (``*-ppo``): train MaskablePPO with the trial's hyper-parameters on one view, evaluating
  the policy on validation seeds every ``eval_every`` decisions; each evaluation is reported to Optuna, so a
  median pruner stops trials that trail the others.

A trial whose loss or parameters become NaN or infinite is pruned (``optuna.TrialPruned``), not crashed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from sb3_flatland.levels import validation_seeds
from sb3_flatland.sim.options import DEFAULT_OPTIONS, SimOptions
from sb3_flatland.registry import hierarchical
from sb3_flatland.specs import pair_text
from sb3_flatland.views import get_view, layer_view
from sb3_flatland.models import model_path
from sb3_flatland.reporting import git_revision
from sb3_flatland.tuning.spaces import TARGET_VIEW, bc_network, ppo_kwargs, suggest

#: The expert that labels the trials' data.
EXPERT_NAME = "pp_decisions"
#: Who drives the layer a target does not train, while collecting its dataset and while scoring a trial.
#: ``dispatch`` trials route with the shipped MAPF (:mod:`sb3_flatland.models`), ``routing`` trials follow the expert's
#: dispatching.
PARTNER = {"dispatch": str(model_path("maze_paper_routing")), "routing": EXPERT_NAME}


def finite_parameters(model: Any) -> bool:
    """Whether every parameter of ``model.policy`` is finite."""
    import torch

    return all(bool(torch.isfinite(p).all()) for p in model.policy.parameters())


def _diverged(trial: Any, message: str):
    """The exception that prunes a diverged trial, its reason kept as the trial attribute ``pruned``."""
    import optuna

    trial.set_user_attr("pruned", f"diverged: {message}")
    return optuna.TrialPruned(f"diverged: {message}")


def validation_success(spec: str, level, seeds, options: SimOptions) -> float:
    """Mean success rate of the controller ``spec`` over ``seeds`` of ``level`` (in this process)."""
    from sb3_flatland.evaluation import evaluate_episode

    return float(np.mean([evaluate_episode(spec, level, s, options).metrics.success_rate for s in seeds]))


@dataclass
class BCObjective:
    """Score an activation x width trial of ``target`` (``mads`` or ``mapf``) by cloning (see the module docstring).

    :param dataset_dir: folder of the fixed dataset's shards (collected by :meth:`prepare` if empty).
    :param level: level of the dataset and of the validation episodes.
    :param episodes: episodes of the dataset; ``val_seeds``: number of validation seeds (900, 901, ...).
    :param bc: settings of the cloning (:class:`~sb3_flatland.training.bc.BCConfig` fields).
    :param trial_dir: where each trial's model is saved (``trial_N/LAYER.zip``).
    :param repeats: network seeds per activation x width cell (the trial's ``seed`` parameter seeds the network
        and the minibatch order, so a cell's score does not depend on the trial's number).
    """

    target: str
    dataset_dir: Path
    trial_dir: Path
    level: Any = 1
    episodes: int = 6
    val_seeds: int = 6
    options: SimOptions = DEFAULT_OPTIONS
    bc: dict = field(default_factory=lambda: {"epochs": 15, "batch_size": 256, "learning_rate": 1e-3, "patience": 3})
    workers: int = 1
    repeats: int = 1

    @property
    def layer(self) -> str:
        return TARGET_VIEW[self.target]

    def prepare(self, progress: bool = True) -> None:
        """Collect the fixed dataset once (resumable; shards already there are kept)."""
        from sb3_flatland.training.trajectories import EXPERT, collect, episode_tasks

        other, partner = layer_view(get_view(self.layer).partner_kind).name, PARTNER[self.layer]
        drivers = ((other, EXPERT if partner == EXPERT_NAME else partner), (self.layer, EXPERT))
        tasks = episode_tasks([self.level], range(20_000, 20_000 + self.episodes), expert=EXPERT_NAME,
                              record=(self.layer,), drivers=tuple(sorted(drivers)), beta=1.0, options=self.options)
        collect(tasks, self.dataset_dir, workers=self.workers, progress=progress)

    def __call__(self, trial: Any) -> float:
        from sb3_flatland.training.bc import BCConfig, behaviour_clone, new_model, save_model
        from sb3_flatland.training.trajectories import load_dataset

        trial.set_user_attr("git_rev", git_revision())
        params = suggest(trial, self.target, self.repeats)
        net = bc_network(self.target, params["activation"], int(params["width"]))
        model = new_model(self.layer, net["policy"], net["policy_kwargs"], decision_set=self.options.decision_set,
                          seed=int(params["seed"]))
        data = load_dataset([self.dataset_dir], self.layer, options=self.options)
        try:
            result = behaviour_clone(model, data, BCConfig.from_dict({**self.bc, "seed": int(params["seed"])}), progress=False)
        except ValueError as exc:  # torch's distributions refuse NaN logits
            raise _diverged(trial, str(exc).splitlines()[0]) from None
        losses = [h["train_loss"] for h in result.history] + ([h["val_loss"] for h in result.history] if result.n_val else [])
        if not all(math.isfinite(x) for x in losses) or not finite_parameters(model):
            raise _diverged(trial, "a NaN or infinite loss or parameter")
        best = result.history[result.best_epoch - 1] if result.best_epoch else result.history[-1]
        trial.set_user_attr("val_loss", float(best["val_loss"]) if result.n_val else float("nan"))
        trial.set_user_attr("val_accuracy", float(best["val_accuracy"]))
        trial.set_user_attr("bc_epochs", len(result.history))
        path = save_model(model, Path(self.trial_dir) / f"trial_{trial.number}" / f"{self.layer}.zip")
        view = get_view(self.layer)
        spec = pair_text({view.layer: str(path), view.partner_kind: PARTNER[self.layer]})
        return validation_success(spec, self.level, validation_seeds(self.val_seeds), self.options)


#: The hyper-parameter file whose view sections PPO trials start from.
PPO_CONF = "zoo_configs/maskable_ppo.yml"


@dataclass
class PPOObjective:
    """Train MaskablePPO on ``view`` with a trial's hyper-parameters; report validation success every
    ``eval_every`` decisions (pruned by the study's pruner), return the last evaluation.

    Everything a trial does not search comes from the view's section of ``conf`` (rl-zoo's way): the policy, its
    extractor, ``n_envs``, ``env_kwargs`` (the reward) and ``action_prior``. Without the prior a fresh routing
    policy stops or deviates two times in three and delivers nobody in a short trial.

    :param n_timesteps: decisions of training per trial (summed over the ``n_envs`` environments).
    :param partner: the other layer's controller (routing / dispatch views), e.g. ``greedy``.
    :param conf: the hyper-parameter file (rl-zoo layout, :func:`~sb3_flatland.training.sb3.load_hyperparams`).
    """

    view: str
    trial_dir: Path
    level: Any = 1
    n_timesteps: int = 20_000
    eval_every: int = 5_000
    val_seeds: int = 6
    partner: Optional[str] = "greedy"
    options: SimOptions = DEFAULT_OPTIONS
    seed: int = 0
    conf: str = PPO_CONF

    def model(self, params: dict) -> Any:
        """A fresh MaskablePPO (with per-train credit when the reward asks for it) of the trial's ``params`` over the view's environments (the config's other settings)."""
        from stable_baselines3.common.env_util import make_vec_env

        from sb3_flatland.training.sb3 import algo_class, apply_action_prior, load_hyperparams, reward_credit, tag_decision_set

        hp = load_hyperparams(self.conf, self.view, "maskable_ppo")
        env_kwargs = dict(hp.env_kwargs, level=self.level, **self.options.as_dict())
        view = get_view(self.view)
        if view.partner_kind is not None:
            env_kwargs["partner"] = self.partner
        venv = make_vec_env(view.env_class(), n_envs=hp.n_envs, seed=self.seed, env_kwargs=env_kwargs)
        kwargs = dict(hp.algo_kwargs, **ppo_kwargs(params))
        kwargs["policy_kwargs"] = dict(hp.algo_kwargs.get("policy_kwargs") or {}, **kwargs["policy_kwargs"])
        cls = algo_class("maskable_ppo", reward_credit(env_kwargs))
        model = cls(hp.policy, venv, seed=self.seed, verbose=0, device="cpu", **kwargs)
        apply_action_prior(model, hp.action_prior)
        tag_decision_set(model, self.options.decision_set)
        return model

    def __call__(self, trial: Any) -> float:
        import optuna

        from sb3_flatland.controllers.policy import PolicyController

        trial.set_user_attr("git_rev", git_revision())
        model = self.model(suggest(trial, f"{self.view}-ppo"))
        seeds = validation_seeds(self.val_seeds)
        success = 0.0
        trained = 0
        while trained < self.n_timesteps:
            chunk = min(self.eval_every, self.n_timesteps - trained)
            try:
                model.learn(total_timesteps=chunk, reset_num_timesteps=trained == 0)
            except ValueError as exc:  # NaN logits refused by torch's distributions
                raise _diverged(trial, str(exc).splitlines()[0]) from None
            trained += chunk
            if not finite_parameters(model):
                raise _diverged(trial, f"NaN or infinite parameters after {trained} decisions")
            learned = PolicyController(model, name=f"trial_{trial.number}")
            view = get_view(self.view)
            controller = learned if view.partner_kind is None else hierarchical({view.layer: learned,
                                                                                 view.partner_kind: self.partner})
            success = validation_success(controller, self.level, seeds, self.options)
            trial.report(success, trained)
            if trial.should_prune():
                trial.set_user_attr("pruned", f"median pruner after {trained} decisions")
                raise optuna.TrialPruned(f"validation success {success:.3f} after {trained} decisions trails the median")
        model.save(Path(self.trial_dir) / f"trial_{trial.number}" / "model.zip")
        return success


def objective_for(target: str, trial_dir: str, level: Any = 1, val_seeds: int = 6, options: Optional[SimOptions] = None,
                  dataset_dir: Optional[str] = None, episodes: int = 6, bc: Optional[dict] = None,
                  n_timesteps: int = 20_000, eval_every: int = 5_000, partner: Optional[str] = "greedy",
                  ppo_conf: str = PPO_CONF, repeats: int = 1):
    """The objective of ``target`` (picklable by name with its options: each worker process builds its own)."""
    if target in ("mads", "mapf"):
        kw = {"bc": bc} if bc else {}
        return BCObjective(target, Path(dataset_dir), Path(trial_dir), level=level, episodes=episodes, val_seeds=val_seeds,
                           options=SimOptions.of(options), repeats=repeats, **kw)
    view = TARGET_VIEW[target]
    return PPOObjective(view, Path(trial_dir), level=level, n_timesteps=n_timesteps, eval_every=eval_every,
                        val_seeds=val_seeds, partner=partner if get_view(view).partner_kind is not None else None, options=SimOptions.of(options),
                        conf=ppo_conf)
