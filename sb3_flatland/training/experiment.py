"""One SB3 training run of a view, set up, trained and evaluated (``scripts/train_sb3.py`` parses into it).

Modelled on rl-zoo3's ``ExperimentManager``: :class:`SB3Run` holds the run's settings (the command's options, one
field each, in the order ``config.yml`` records them) and does the run in steps::

    run = SB3Run(view="routing", level=1, partner="greedy", init="pp_decisions", command="python scripts/train_sb3.py ...")
    run.check()
    table = run.run()        # setup() -> build() -> open_run_dir() -> learn() -> evaluate()

A resumed run first reads its folder (:meth:`SB3Run.resume_from`). Runs live in ``logs/{algo}/{view}_{N}/``
(see :mod:`sb3_flatland.training.sb3` for the folder's files). Errors are :class:`~sb3_flatland.errors.Sb3FlatlandError`
(most of them :class:`~sb3_flatland.training.sb3.ConfigError`), with the messages the command prints as they are.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Collection, Optional

import yaml

from sb3_flatland.training.sb3 import ALGOS, ConfigError
from sb3_flatland.levels import LevelLike
from sb3_flatland.observations.conflict_graph import GRAPH_HORIZON_ATTR
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.specs import pair_text
from sb3_flatland.views import VIEWS as VIEW_TABLE, get_view, view_of_space

#: The views SB3 trains.
VIEWS = tuple(VIEW_TABLE)
#: Settings a resumed run takes from its ``config.yml`` unless they are given again.
RESUMED_SETTINGS = ("algo", "view", "level", "partner", "decision_set", "mapf_layout", "shield", "credit", "seed", "conf",
                    "n_envs", "vec_env", "eval_freq", "init")


def _plain(value) -> str:
    """``policy_kwargs`` as the YAML would write them (classes by name), for error messages."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_plain(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_plain(v) for v in value) + "]"
    return getattr(value, "__name__", repr(value))


def load_init_model(path: str, view: str, decision_set: str):
    """The saved model ``path`` (:func:`~sb3_flatland.controllers.policy.load_model`), checked as the start of a
    ``view`` run under ``decision_set``.

    :raises ConfigError: for a missing file, a file that is no SB3 model, or a model of another view or decision set.
    """
    from sb3_flatland.controllers.policy import load_model
    from sb3_flatland.errors import PartnerModelError
    from sb3_flatland.training.sb3 import DECISION_SET_ATTR, LEGACY_DECISION_SET

    try:
        model = load_model(path, device="cpu")
    except PartnerModelError as exc:
        cause = exc.__cause__
        if cause is None:
            raise ConfigError(f"--init model {path!r} does not exist") from None
        raise ConfigError(f"--init {path!r} is not a Stable-Baselines3 model ({type(cause).__name__}: "
                          f"{str(cause).splitlines()[0]})") from None
    except Exception:  # a zip without the data or weights SB3 needs to build the model
        raise ConfigError(f"--init {path!r} is not a Stable-Baselines3 model (no observation space or policy weights)") from None
    found = view_of_space(model.observation_space)
    found = found.name if found is not None else None
    if found != view:
        what = f"a model of the {found} view" if found else f"a model observing {model.observation_space}, no view of this version"
        raise ConfigError(f"--init {path!r} is {what}, not of the {view} view")
    trained = str(getattr(model, DECISION_SET_ATTR, LEGACY_DECISION_SET))
    if trained != decision_set:
        raise ConfigError(f"--init {path!r} was trained under decision set {trained!r}, not {decision_set!r}; "
                          f"pass --decision-set {trained} to start from it")
    return model


def load_init_policy(model, init, path: str) -> None:
    """Copy the policy weights of the model ``init`` (of :func:`load_init_model`) into ``model.policy``.

    :raises ConfigError: when the model's network (layers, widths, activation) is not the one of ``path``.
    """
    import torch

    policy_kwargs = dict(init.policy_kwargs or {})
    hint = f"(the model was built with policy_kwargs {_plain(policy_kwargs)})"
    # Same shapes with another activation would load without complaint and compute something else.
    saved_act = policy_kwargs.get("activation_fn", torch.nn.Tanh)
    own_act = getattr(model.policy, "activation_fn", saved_act)
    if saved_act is not own_act:
        raise ConfigError(f"the network of {path!r} does not match the config's policy_kwargs; activation_fn "
                          f"{saved_act.__name__} in the model, {own_act.__name__} in the config {hint}")
    try:
        model.policy.load_state_dict(init.policy.state_dict(), strict=True)
    except RuntimeError as exc:
        details = [line.strip() for line in str(exc).splitlines()[1:] if line.strip()]
        detail = details[0] if details else str(exc)
        raise ConfigError(f"the network of {path!r} does not match the config's policy_kwargs; {detail} {hint}") from None


def start_policy(init: Optional[str], view: str, run_dir: Path) -> Optional[str]:
    """The model a run started from: its ``init`` file, or the clone of its warm start (None: a fresh policy)."""
    from sb3_flatland.training.warm_start import VIEW_LAYERS, is_expert

    if init is None:
        return None
    if is_expert(init):
        return str(Path(run_dir) / "warm_start" / f"{VIEW_LAYERS[view][0]}.zip")
    return init


@dataclass
class SB3Run:
    """The settings of one run (the options of ``scripts/train_sb3.py``) and its steps.

    :param command: the command line recorded in ``command.txt`` and under the evaluation table.
    """

    algo: str = "maskable_ppo"
    view: str = "routing"
    level: LevelLike = 1
    timesteps: Optional[int] = None
    partner: Optional[str] = None
    decision_set: Optional[str] = None
    #: The MAPF layout of a routing or timestep run (None: the config's ``env_kwargs``, else ``paper``).
    mapf_layout: Optional[str] = None
    shield: bool = False
    #: The reward's credit (``global`` or ``train``; None: the config's ``env_kwargs.reward``).
    credit: Optional[str] = None
    seed: int = 0
    n_envs: Optional[int] = None
    vec_env: str = "dummy"
    #: Decisions between validations (None: the config's ``eval_freq``).
    eval_freq: Optional[int] = None
    conf: str = "zoo_configs/maskable_ppo.yml"
    log_root: str = "logs"
    resume: Optional[str] = None
    init: Optional[str] = None
    eval_seeds: int = 50
    eval_workers: int = 2
    device: str = "auto"
    torch_threads: int = 1
    no_progress: bool = False
    command: str = dataclasses.field(default="", metadata={"recorded": False})

    def __post_init__(self) -> None:
        self.run_dir: Optional[Path] = None  # set by resume_from, else made by open_run_dir
        self.resume_ckpt: Optional[Path] = None

    def settings(self) -> dict:
        """The settings as ``config.yml`` records them (``args``, in field order, less the command)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.metadata.get("recorded", True)}

    def resume_from(self, target: str, given: Collection[str] = ()) -> None:
        """Continue the run folder (or from the checkpoint file) ``target``: its latest checkpoint, and the
        :data:`RESUMED_SETTINGS` of its ``config.yml`` but those in ``given`` (set again by the caller).

        :raises ConfigError: for a target that is neither, or a folder with no checkpoint (but after an expert warm start).
        """
        from sb3_flatland.training.sb3 import latest_checkpoint
        from sb3_flatland.training.warm_start import is_expert

        path = Path(target)
        if path.is_dir():
            self.resume_ckpt, self.run_dir = latest_checkpoint(path), path
        elif path.is_file():
            self.resume_ckpt = path
            self.run_dir = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        else:
            raise ConfigError(f"--resume {target!r} is neither a run folder nor a checkpoint file")
        config = self.run_dir / "config.yml"
        saved = yaml.safe_load(config.read_text())["args"] if config.exists() else {}
        # No checkpoint yet is fine after an expert warm start: it resumes, then PPO starts from its clone.
        if self.resume_ckpt is None and not is_expert(saved.get("init")):
            raise ConfigError(f"no checkpoint in {path}/checkpoints to resume from")
        # ``init`` only goes back into config.yml: a resumed run loads its checkpoint, not the init weights.
        for key in RESUMED_SETTINGS:
            if key in saved and key not in given:
                setattr(self, key, saved[key])
        self.resume = target

    def check(self) -> None:
        """:raises ConfigError: for an unknown algo, view or vec_env."""
        if self.algo not in ALGOS:
            raise ConfigError(f"unknown algo {self.algo!r}; known: {', '.join(ALGOS)}")
        if self.view not in VIEW_TABLE:
            raise ConfigError(f"unknown view {self.view!r}; known: {', '.join(VIEWS)}")
        if self.vec_env not in ("dummy", "subproc"):
            raise ConfigError(f"unknown --vec-env {self.vec_env!r}; use dummy or subproc")

    @property
    def _resumed(self) -> bool:
        return self.resume_ckpt is not None

    def setup(self) -> None:
        """Read the config and check everything that can refuse the run before any folder is made: the
        hyper-parameters, the env (a bad partner), the warm start's settings and an ``init`` model."""
        from sb3_flatland.levels import get_level
        from sb3_flatland.sim.decision_sets import DEFAULT_DECISION_SET
        from sb3_flatland.training.sb3 import check_checkpoint_decision_set, checkpoint_attribute, load_hyperparams
        from sb3_flatland.training.warm_start import is_expert, warm_start_section

        warnings.filterwarnings("ignore", category=UserWarning)
        import torch

        torch.set_num_threads(self.torch_threads)
        self.level_ = level = get_level(self.level)
        self.hp = hp = load_hyperparams(self.conf, self.view, self.algo)
        self.n_envs_ = self.n_envs or hp.n_envs
        self.total = self.timesteps or hp.n_timesteps
        spec = get_view(self.view)
        self.view_cls = spec.env_class()
        both_layers = spec.partner_kind is None
        self.partner_ = partner = self.partner if not both_layers else None
        if both_layers and self.partner:
            raise ConfigError(f"the {self.view} view decides for both layers and takes no --partner (got {self.partner!r})")
        env_kwargs = dict(hp.env_kwargs, level=level.name if level.name.isdigit() else level, partner=partner)
        if self.decision_set is not None:
            env_kwargs["decision_set"] = self.decision_set
        if self.mapf_layout is not None:
            if not spec.takes_mapf_layout:
                raise ConfigError(f"the {self.view} view has no MAPF layout (--mapf-layout {self.mapf_layout!r})")
            env_kwargs["mapf_layout"] = self.mapf_layout
        if self.shield:
            env_kwargs["shield"] = True
        if self.credit is not None:
            env_kwargs["reward"] = dict(env_kwargs.get("reward") or {}, credit=self.credit)
        env_kwargs.setdefault("decision_set", DEFAULT_DECISION_SET)
        try:  # the run's simulator options, checked once: every env, the warm start and the final evaluation use them
            self.options_ = SimOptions(env_kwargs["decision_set"], env_kwargs.get("shield", False))
        except TypeError as exc:
            raise ConfigError(f"{self.conf} [{self.view}] env_kwargs: {exc}") from None
        decision_set = self.options_.decision_set
        if self._resumed:
            check_checkpoint_decision_set(self.resume_ckpt, decision_set)
        # On a resumed run, init is only the record of what the run started from: the checkpoint is loaded.
        self.warm_section = None
        if self.init and not self._resumed and is_expert(self.init):
            # Checked now (a bad warm_start mapping, the monolithic view), the clone is made once the run folder is.
            network = {"policy": hp.policy, "policy_kwargs": dict(hp.raw.get("policy_kwargs") or {})}
            self.warm_section = warm_start_section(self.view, self.level, partner or "greedy", self.init, self.options_, network,
                                                   hp.warm_start, mapf_layout=env_kwargs.get("mapf_layout", "paper"))
        self.init_model = (load_init_model(self.init, self.view, decision_set)
                           if self.init and not self._resumed and self.warm_section is None else None)
        if get_view(self.view).takes_mapf_layout:
            # The routing and timestep views build the MAPF layout the policy was trained on (a clone's or the checkpoint's own).
            from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR

            if self.init_model is not None:
                env_kwargs["mapf_layout"] = str(getattr(self.init_model, MAPF_LAYOUT_ATTR, "paper"))
            elif self._resumed:
                env_kwargs["mapf_layout"] = str(checkpoint_attribute(self.resume_ckpt, MAPF_LAYOUT_ATTR, env_kwargs.get("mapf_layout", "paper")))
        if self.algo == "ppo":
            env_kwargs["masked_action"] = "default"
        self.env_kwargs = env_kwargs
        # Fail fast (a bad partner path or view) before any folder is made.
        self.view_cls(**env_kwargs)

    def _config(self) -> dict:
        return dict(self.settings(), n_envs=self.n_envs_, timesteps=self.total)

    def build(self) -> None:
        """The envs, the warm start of an expert ``init`` (which makes the run folder: it writes there) and the model."""
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        from sb3_flatland.training.sb3 import (
            algo_class, apply_action_prior, dump_config, next_run_dir, resolve_policy, reward_credit, tag_decision_set,
            validation_seeds,
        )
        from sb3_flatland.training.warm_start import warm_start

        hp, env_kwargs, n_envs = self.hp, self.env_kwargs, self.n_envs_
        vec_cls = SubprocVecEnv if self.vec_env == "subproc" and n_envs > 1 else DummyVecEnv
        self.venv = make_vec_env(self.view_cls, n_envs=n_envs, seed=self.seed, env_kwargs=env_kwargs, vec_env_cls=vec_cls)
        self.val_seeds = validation_seeds(hp.eval_episodes)
        self.eval_env = Monitor(self.view_cls(**dict(env_kwargs, seeds=list(self.val_seeds))))

        cls = algo_class(self.algo, reward_credit(env_kwargs))
        if self.warm_section is not None:
            # The folder first: the warm start writes into it (and resumes there when interrupted).
            if self.run_dir is None:
                self.run_dir = next_run_dir(self.log_root, self.algo, self.view)
            dump_config(Path(self.run_dir), self._config(), hp)
            print(f"warm start: cloning {self.init} behind {self.partner_ or 'greedy'} into {self.run_dir}/warm_start")
            t0 = time.perf_counter()
            start_model = warm_start(self.run_dir, self.warm_section, workers=self.eval_workers, progress=not self.no_progress)
            with (Path(self.run_dir) / "training_time.txt").open("a") as f:
                f.write(f"warm start: {time.perf_counter() - t0:.1f} s this session\n")
            self.init_model = load_init_model(str(start_model), self.view, self.options_.decision_set)
        if self._resumed:
            model = cls.load(self.resume_ckpt, env=self.venv, device=self.device)
        else:
            model = cls(resolve_policy(hp.policy), self.venv, seed=self.seed, device=self.device, verbose=0, **hp.algo_kwargs)
            # No action_prior on an init policy: a cloned policy already has the expert's preferences.
            if self.init_model is not None:
                try:
                    load_init_policy(model, self.init_model, self.init)
                except ConfigError:
                    self.venv.close()
                    raise
            else:
                apply_action_prior(model, hp.action_prior)
        tag_decision_set(model, self.options_.decision_set)
        if get_view(self.view).takes_mapf_layout:
            from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR

            setattr(model, MAPF_LAYOUT_ATTR, env_kwargs.get("mapf_layout", "paper"))
        if GRAPH_HORIZON_ATTR in get_view(self.view).model_attrs:
            from sb3_flatland.observations.conflict_graph import DEFAULT_HORIZON

            setattr(model, GRAPH_HORIZON_ATTR, int(env_kwargs.get("horizon", DEFAULT_HORIZON)))
        self.model = model

    def open_run_dir(self) -> Path:
        """The run folder (made only once nothing can refuse the run: an init of another network refuses it in
        :meth:`build`), with ``config.yml`` and the command appended to ``command.txt``."""
        from sb3_flatland.training.sb3 import dump_config, next_run_dir

        if self.run_dir is None:
            self.run_dir = next_run_dir(self.log_root, self.algo, self.view)
        run_dir = self.run_dir = Path(self.run_dir)
        self.model.tensorboard_log = str(run_dir / "tb")
        dump_config(run_dir, self._config(), self.hp)
        with (run_dir / "command.txt").open("a") as f:
            f.write(self.command + "\n")
        if self._resumed:
            print(f"resuming {self.resume_ckpt} at {self.model.num_timesteps} timesteps")
        elif self.init_model is not None:
            print(f"starting from the policy of {self.init}")
        self.start_policy = start_policy(self.init, self.view, run_dir)
        return run_dir

    def callbacks(self) -> list:
        """Periodic checkpoints, validation (best_model.zip; a resumed run's log goes on) and the critic warm-up."""
        from stable_baselines3.common.callbacks import CheckpointCallback

        from sb3_flatland.training.sb3 import critic_warmup_callback, restore_eval_history

        hp, run_dir, n_envs = self.hp, self.run_dir, self.n_envs_
        every = max(hp.checkpoint_freq // n_envs, 1)
        callbacks = [CheckpointCallback(save_freq=every, save_path=str(run_dir / "checkpoints"), name_prefix="model")]
        eval_every = max((self.eval_freq or hp.eval_freq) // n_envs, 1)
        if self.algo == "maskable_ppo":
            from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback as EvalCallback
        else:
            from stable_baselines3.common.callbacks import EvalCallback
        callbacks.append(EvalCallback(self.eval_env, n_eval_episodes=len(self.val_seeds), eval_freq=eval_every,
                                      best_model_save_path=str(run_dir), log_path=str(run_dir), deterministic=True))
        if self._resumed:
            restore_eval_history(callbacks[-1], run_dir)
        if hp.critic_warmup and self.start_policy is not None:
            callbacks.append(critic_warmup_callback(hp.critic_warmup))
        return callbacks

    def learn(self) -> None:
        """Train up to the run's timesteps, then save ``model.zip`` (and a last checkpoint)."""
        from stable_baselines3.common.callbacks import CallbackList

        model, run_dir = self.model, self.run_dir
        callbacks = self.callbacks()
        self.remaining = self.total - model.num_timesteps
        start = time.perf_counter()
        if self.remaining > 0:
            try:
                model.learn(total_timesteps=self.remaining, callback=CallbackList(callbacks), progress_bar=not self.no_progress,
                            reset_num_timesteps=not self._resumed, tb_log_name="run")
            except KeyboardInterrupt:
                # Keep what was trained since the last periodic checkpoint: --resume starts from here.
                model.save(run_dir / "checkpoints" / f"model_{model.num_timesteps}_steps.zip")
                raise
        self.wall = wall = time.perf_counter() - start
        model.save(run_dir / "model.zip")
        # The end of the run is a checkpoint too, so --resume --timesteps N extends it from where it stopped.
        (run_dir / "checkpoints").mkdir(exist_ok=True)
        shutil.copyfile(run_dir / "model.zip", run_dir / "checkpoints" / f"model_{model.num_timesteps}_steps.zip")
        # The simulator steps behind the decisions (the budget the learned-agent gate compares), validation apart.
        sim_steps = sum(self.venv.get_attr("simulated_steps"))
        val_steps = self.eval_env.get_wrapper_attr("simulated_steps")
        self.venv.close()
        with (run_dir / "training_time.txt").open("a") as f:
            f.write(f"{model.num_timesteps} timesteps, {wall:.1f} s this session, n_envs={self.n_envs_}, device={model.device}, "
                    f"simulator steps this session: {sim_steps} training + {val_steps} validation\n")
        print(f"trained {model.num_timesteps} decisions in {wall:.0f} s; run folder {run_dir}")

    def evaluation_specs(self) -> list[str]:
        """The trained policy, the policy it started from (an init), and the heuristic of its layer, each beside the partner."""
        best = self.run_dir / "best_model.zip"
        trained = best if best.exists() else self.run_dir / "model.zip"
        other = self.partner_ or "greedy"
        own = [trained] + ([self.start_policy] if self.start_policy is not None else [])
        view = get_view(self.view)
        if view.partner_kind is None:
            return [str(m) for m in own] + ["greedy"]
        return [pair_text({view.layer: str(m), view.partner_kind: other}) for m in own + ["greedy"]]

    def evaluate(self) -> str:
        """The final evaluation on the test seeds 0..eval_seeds-1, through the same evaluator as every baseline:
        ``evaluation.csv/.md/.png`` in the run folder; returns the table."""
        from sb3_flatland.evaluation import controller_name, drop_records, evaluate
        from sb3_flatland.reporting import write_report

        run_dir, level = self.run_dir, self.level_
        options = self.options_
        specs = self.evaluation_specs()
        if self.remaining > 0:
            # Rows of an earlier session of this run describe an older checkpoint; the partner's stay valid.
            drop_records(run_dir / "evaluation.csv", controller_name(specs[0], options))
        rows = evaluate(specs, [level], range(self.eval_seeds), run_dir / "evaluation.csv", workers=self.eval_workers,
                        progress=not self.no_progress, options=options)
        names = [controller_name(spec, options) for spec in specs]
        rows = [r for r in rows if r["controller"] in names and r["seed"] < self.eval_seeds]
        return write_report(
            rows, run_dir / "evaluation",
            heading=f"{self.algo} {self.view} view, level {level.name}: evaluation on seeds 0-{self.eval_seeds - 1}, "
            f"decision set {options.decision_set}" + (", under the shield" if options.shield else ""),
            intro=f"Trained for {self.model.num_timesteps} decisions ({self.wall:.0f} s wall time this session, {self.n_envs_} envs).",
            command=self.command,
            figure_title=f"{self.view} view, level {level.name}",
        )

    def run(self) -> str:
        """Every step in order; returns the evaluation table."""
        self.setup()
        self.build()
        self.open_run_dir()
        self.learn()
        return self.evaluate()


__all__ = ["RESUMED_SETTINGS", "SB3Run", "VIEWS", "load_init_model", "load_init_policy", "start_policy"]
