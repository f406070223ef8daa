"""Train a view with MaskablePPO (or PPO) and evaluate the result with the shared evaluator.

Examples::

    python scripts/train_sb3.py --algo maskable_ppo --view routing --level 1 --partner greedy
    python scripts/train_sb3.py --view dispatch --partner logs/maskable_ppo/routing_1/best_model.zip   # hierarchical
    python scripts/train_sb3.py --resume logs/maskable_ppo/routing_1                                   # continue a run
    python scripts/train_sb3.py --view routing --init results/maze/routing.zip                        # fine-tune a cloned policy
    python scripts/train_sb3.py --view routing --partner greedy --init pp_decisions                   # clone an expert first

Hyper-parameters come from ``--conf`` (rl-zoo3 layout: one section per view). Runs live in
``logs/{algo}/{view}_{N}/`` with the model, config, command, checkpoints and TensorBoard logs.
"""

from __future__ import annotations

import shutil
import sys
import time
import warnings
from pathlib import Path

import yaml

from sb3_flatland.cli import ArgumentParser, command_line, fail, interrupt_on_termination, non_negative_int, positive_int

ROOT = Path(__file__).resolve().parents[2]  # the repository of an editable install


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="train_sb3.py", description="Train a dispatch, routing, monolithic or timestep view with SB3.")
    p.add_argument("--algo", default="maskable_ppo", help="maskable_ppo (default) or ppo (no masks, for comparison)")
    p.add_argument("--view", default="routing", help="routing (default), dispatch, monolithic or timestep (the joint student)")
    p.add_argument("--level", type=non_negative_int, default=1, help="training level 0-4 (default 1)")
    p.add_argument("--timesteps", type=positive_int, help="total decisions to train on (default: the config's n_timesteps)")
    p.add_argument("--partner", help="the other layer: a heuristic name or a trained model path (default: greedy)")
    p.add_argument("--decision-set", metavar="SET",
                   help="where on-map trains are asked: signals, single_signals, decision_points or every_cell (default: the config's "
                   "env_kwargs, else signals); a resumed run must keep the set its checkpoint was trained under")
    p.add_argument("--seed", type=non_negative_int, default=0, help="training seed (default 0)")
    p.add_argument("--n-envs", type=positive_int, help="parallel envs (default: the config's n_envs)")
    p.add_argument("--vec-env", default="dummy", help="dummy (default) or subproc")
    p.add_argument("--conf", default=str(ROOT / "zoo_configs" / "maskable_ppo.yml"), help="hyper-parameter YAML")
    p.add_argument("--log-root", default=str(ROOT / "logs"), help="root of the run folders (default logs/)")
    p.add_argument("--resume", metavar="RUN_DIR_OR_CHECKPOINT", help="continue a run from its latest checkpoint (or the given .zip)")
    p.add_argument("--init", metavar="MODEL_OR_EXPERT",
                   help="start a new run from the policy weights of a saved model (e.g. a behavioural clone of "
                   "scripts/train_bc.py) instead of a fresh policy; it must be of --view, of the run's decision set and "
                   "of the config's network. An expert name (pp_decisions, conflict_aware, greedy) instead clones that "
                   "expert into the config's network first, behind the partner, with the config's warm_start settings "
                   "(RUN_DIR/warm_start/). The config's action_prior is not applied")
    p.add_argument("--eval-seeds", type=positive_int, default=50, help="test seeds 0..N-1 of the final evaluation (default 50)")
    p.add_argument("--eval-workers", type=positive_int, default=2, help="processes for the final evaluation (default 2)")
    p.add_argument("--device", default="auto", help="torch device (default auto)")
    p.add_argument("--torch-threads", type=positive_int, default=1,
                   help="torch threads (default 1: the networks are small, and torch's thread pool on busy cores runs "
                   "the joint policy's rollouts 3x slower than one thread)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    # A job stopped with SIGTERM (a scheduler, `kill`) saves its checkpoint like Ctrl-C does.
    interrupt_on_termination()
    parser = build_parser()
    args = parser.parse_args(argv)
    argv_used = argv if argv is not None else sys.argv[1:]
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.training.sb3 import ALGOS, latest_checkpoint
    from sb3_flatland.training.warm_start import is_expert

    if args.init and args.resume:
        # A resumed run continues its own checkpoint; the weights it started from are in its config.yml.
        fail(parser.prog, "--init starts a new run and cannot be combined with --resume")
    resume_ckpt = None
    if args.resume:
        target = Path(args.resume)
        if target.is_dir():
            resume_ckpt = latest_checkpoint(target)
            run_dir = target
        elif target.is_file():
            resume_ckpt = target
            run_dir = target.parent.parent if target.parent.name == "checkpoints" else target.parent
        else:
            fail(parser.prog, f"--resume {args.resume!r} is neither a run folder nor a checkpoint file")
        saved = yaml.safe_load((run_dir / "config.yml").read_text())["args"] if (run_dir / "config.yml").exists() else {}
        # No checkpoint yet is fine after an expert warm start: it resumes, then PPO starts from its clone.
        if resume_ckpt is None and not is_expert(saved.get("init")):
            fail(parser.prog, f"no checkpoint in {target}/checkpoints to resume from")
        # ``init`` only goes back into config.yml: a resumed run loads its checkpoint, not the init weights.
        for key in ("algo", "view", "level", "partner", "decision_set", "seed", "conf", "n_envs", "vec_env", "init"):
            if key in saved and f"--{key.replace('_', '-')}" not in argv_used:
                setattr(args, key, saved[key])
    if args.algo not in ALGOS:
        fail(parser.prog, f"unknown algo {args.algo!r}; known: {', '.join(ALGOS)}")
    if args.view not in ("routing", "dispatch", "monolithic", "timestep"):
        fail(parser.prog, f"unknown view {args.view!r}; known: routing, dispatch, monolithic, timestep")
    if args.vec_env not in ("dummy", "subproc"):
        fail(parser.prog, f"unknown --vec-env {args.vec_env!r}; use dummy or subproc")
    try:
        return train(args, argv_used, resume_ckpt, run_dir if args.resume else None)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    except KeyboardInterrupt:
        print("\ninterrupted: the latest checkpoint is kept; continue with --resume RUN_DIR", file=sys.stderr)
        return 130


def _plain(value) -> str:
    """``policy_kwargs`` as the YAML would write them (classes by name), for error messages."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_plain(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_plain(v) for v in value) + "]"
    return getattr(value, "__name__", repr(value))


def read_init_policy(path: str, view: str, decision_set: str) -> dict:
    """The policy weights (and build settings) of the saved model ``path``, to start a ``view`` run under
    ``decision_set`` from.

    :param path: a model saved by SB3 (``.zip`` may be left out).
    :return: ``{"state": policy state dict, "policy_kwargs": the model's policy_kwargs}``.
    :raises ConfigError: for a missing file, a file that is no SB3 model, or a model of another view or decision set.
    """
    from stable_baselines3.common.save_util import load_from_zip_file

    from sb3_flatland.controllers.policy import view_of_space
    from sb3_flatland.training.sb3 import DECISION_SET_ATTR, LEGACY_DECISION_SET, ConfigError

    file = Path(path)
    if not file.exists() and file.with_suffix(".zip").is_file():
        file = file.with_suffix(".zip")
    if not file.is_file():
        raise ConfigError(f"--init model {path!r} does not exist")
    try:
        data, params, _ = load_from_zip_file(file, device="cpu", load_data=True)
    except Exception as exc:  # SB3 raises several kinds for files that are no model
        raise ConfigError(f"--init {path!r} is not a Stable-Baselines3 model ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
    if not data or "observation_space" not in data or "policy" not in (params or {}):
        raise ConfigError(f"--init {path!r} is not a Stable-Baselines3 model (no observation space or policy weights)")
    found = view_of_space(data["observation_space"])
    if found != view:
        what = f"a model of the {found} view" if found else f"a model observing {data['observation_space']}, no view of this version"
        raise ConfigError(f"--init {path!r} is {what}, not of the {view} view")
    trained = str(data.get(DECISION_SET_ATTR, LEGACY_DECISION_SET))  # the zip is read already
    if trained != decision_set:
        raise ConfigError(f"--init {path!r} was trained under decision set {trained!r}, not {decision_set!r}; "
                          f"pass --decision-set {trained} to start from it")
    from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR

    return {"state": params["policy"], "policy_kwargs": dict(data.get("policy_kwargs") or {}),
            "mapf_layout": str(data.get(MAPF_LAYOUT_ATTR, "paper"))}


def load_init_policy(model, init: dict, path: str) -> None:
    """Copy the policy weights ``init`` (of :func:`read_init_policy`) into ``model.policy``.

    :raises ConfigError: when the model's network (layers, widths, activation) is not the one of ``path``.
    """
    import torch

    from sb3_flatland.training.sb3 import ConfigError

    hint = f"(the model was built with policy_kwargs {_plain(init['policy_kwargs'])})"
    # Same shapes with another activation would load without complaint and compute something else.
    saved_act = init["policy_kwargs"].get("activation_fn", torch.nn.Tanh)
    own_act = getattr(model.policy, "activation_fn", saved_act)
    if saved_act is not own_act:
        raise ConfigError(f"the network of {path!r} does not match the config's policy_kwargs; activation_fn "
                          f"{saved_act.__name__} in the model, {own_act.__name__} in the config {hint}")
    try:
        model.policy.load_state_dict(init["state"], strict=True)
    except RuntimeError as exc:
        details = [line.strip() for line in str(exc).splitlines()[1:] if line.strip()]
        detail = details[0] if details else str(exc)
        raise ConfigError(f"the network of {path!r} does not match the config's policy_kwargs; {detail} {hint}") from None


def _start_policy(init: str | None, view: str, run_dir: Path) -> str | None:
    """The model a run started from: its ``--init`` file, or the clone of its warm start (None: a fresh policy)."""
    from sb3_flatland.training.warm_start import VIEW_LAYERS, is_expert

    if init is None:
        return None
    if is_expert(init):
        return str(Path(run_dir) / "warm_start" / f"{VIEW_LAYERS[view][0]}.zip")
    return init


def train(args, argv_used, resume_ckpt, run_dir) -> int:
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from sb3_flatland.envs import VIEW_CLASSES
    from sb3_flatland.evaluation import controller_name, drop_records, evaluate
    from sb3_flatland.levels import get_level
    from sb3_flatland.reporting import write_report
    from sb3_flatland.sim.decision_sets import DEFAULT_DECISION_SET
    from sb3_flatland.training.sb3 import (
        ConfigError, algo_class, apply_action_prior, check_checkpoint_decision_set, checkpoint_attribute,
        critic_warmup_callback, dump_config, load_hyperparams, next_run_dir, resolve_policy, restore_eval_history,
        tag_decision_set, validation_seeds,
    )
    from sb3_flatland.training.warm_start import is_expert, warm_start, warm_start_section

    warnings.filterwarnings("ignore", category=UserWarning)
    import torch

    torch.set_num_threads(args.torch_threads)
    level = get_level(args.level)
    hp = load_hyperparams(args.conf, args.view, args.algo)
    n_envs = args.n_envs or hp.n_envs
    total = args.timesteps or hp.n_timesteps
    view_cls = VIEW_CLASSES[args.view]
    both_layers = args.view in ("monolithic", "timestep")
    partner = args.partner if not both_layers else None
    if both_layers and args.partner:
        raise ConfigError(f"the {args.view} view decides for both layers and takes no --partner (got {args.partner!r})")
    env_kwargs = dict(hp.env_kwargs, level=level.name if level.name.isdigit() else level, partner=partner)
    if args.decision_set is not None:
        env_kwargs["decision_set"] = args.decision_set
    decision_set = env_kwargs.setdefault("decision_set", DEFAULT_DECISION_SET)
    if resume_ckpt is not None:
        check_checkpoint_decision_set(resume_ckpt, decision_set)
    # On a resumed run, args.init is only the record of what the run started from: the checkpoint is loaded.
    warm_section = None
    if args.init and resume_ckpt is None and is_expert(args.init):
        # Checked now (a bad warm_start mapping, the monolithic view), the clone is made once the run folder is.
        network = {"policy": hp.policy, "policy_kwargs": dict(hp.raw.get("policy_kwargs") or {})}
        warm_section = warm_start_section(args.view, args.level, partner or "greedy", args.init, decision_set, network,
                                          hp.warm_start, mapf_layout=env_kwargs.get("mapf_layout", "paper"))
    init_policy = (read_init_policy(args.init, args.view, decision_set)
                   if args.init and resume_ckpt is None and warm_section is None else None)
    if args.view in ("routing", "timestep"):
        # The routing and timestep views build the MAPF layout the policy was trained on (a clone's or the checkpoint's own).
        from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR

        if init_policy is not None:
            env_kwargs["mapf_layout"] = init_policy["mapf_layout"]
        elif resume_ckpt is not None:
            env_kwargs["mapf_layout"] = str(checkpoint_attribute(resume_ckpt, MAPF_LAYOUT_ATTR, env_kwargs.get("mapf_layout", "paper")))
    if args.algo == "ppo":
        env_kwargs["masked_action"] = "default"
    # Fail fast (a bad partner path or view) before any folder is made.
    view_cls(**env_kwargs)

    vec_cls = SubprocVecEnv if args.vec_env == "subproc" and n_envs > 1 else DummyVecEnv
    venv = make_vec_env(view_cls, n_envs=n_envs, seed=args.seed, env_kwargs=env_kwargs, vec_env_cls=vec_cls)
    val_seeds = validation_seeds(hp.eval_episodes)
    eval_env = Monitor(view_cls(**dict(env_kwargs, seeds=list(val_seeds))))

    cls = algo_class(args.algo)
    if warm_section is not None:
        # The folder first: the warm start writes into it (and resumes there when interrupted).
        if run_dir is None:
            run_dir = next_run_dir(args.log_root, args.algo, args.view)
        dump_config(Path(run_dir), dict(vars(args), n_envs=n_envs, timesteps=total), hp)
        print(f"warm start: cloning {args.init} behind {partner or 'greedy'} into {run_dir}/warm_start")
        t0 = time.perf_counter()
        start_model = warm_start(run_dir, warm_section, workers=args.eval_workers, progress=not args.no_progress)
        with (Path(run_dir) / "training_time.txt").open("a") as f:
            f.write(f"warm start: {time.perf_counter() - t0:.1f} s this session\n")
        init_policy = read_init_policy(str(start_model), args.view, decision_set)
    if resume_ckpt is not None:
        model = cls.load(resume_ckpt, env=venv, device=args.device)
    else:
        model = cls(resolve_policy(hp.policy), venv, seed=args.seed, device=args.device, verbose=0, **hp.algo_kwargs)
        # No action_prior on an --init policy: a cloned policy already has the expert's preferences.
        if init_policy is not None:
            try:
                load_init_policy(model, init_policy, args.init)
            except ConfigError:
                venv.close()
                raise
        else:
            apply_action_prior(model, hp.action_prior)
    tag_decision_set(model, decision_set)
    if args.view in ("routing", "timestep"):
        setattr(model, MAPF_LAYOUT_ATTR, env_kwargs.get("mapf_layout", "paper"))
    if args.view == "timestep":
        from sb3_flatland.observations.conflict_graph import DEFAULT_HORIZON, GRAPH_HORIZON_ATTR

        setattr(model, GRAPH_HORIZON_ATTR, int(env_kwargs.get("horizon", DEFAULT_HORIZON)))

    # The folder is made only once nothing can refuse the run (an --init of another network refuses it above).
    if run_dir is None:
        run_dir = next_run_dir(args.log_root, args.algo, args.view)
    run_dir = Path(run_dir)
    model.tensorboard_log = str(run_dir / "tb")
    dump_config(run_dir, dict(vars(args), n_envs=n_envs, timesteps=total), hp)
    command = command_line(__file__, argv_used)
    with (run_dir / "command.txt").open("a") as f:
        f.write(command + "\n")
    if resume_ckpt is not None:
        print(f"resuming {resume_ckpt} at {model.num_timesteps} timesteps")
    elif init_policy is not None:
        print(f"starting from the policy of {args.init}")
    start_policy = _start_policy(args.init, args.view, run_dir)

    every = max(hp.checkpoint_freq // n_envs, 1)
    callbacks = [CheckpointCallback(save_freq=every, save_path=str(run_dir / "checkpoints"), name_prefix="model")]
    eval_every = max(hp.eval_freq // n_envs, 1)
    if args.algo == "maskable_ppo":
        from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback

        callbacks.append(MaskableEvalCallback(eval_env, n_eval_episodes=len(val_seeds), eval_freq=eval_every,
                                              best_model_save_path=str(run_dir), log_path=str(run_dir), deterministic=True))
    else:
        from stable_baselines3.common.callbacks import EvalCallback

        callbacks.append(EvalCallback(eval_env, n_eval_episodes=len(val_seeds), eval_freq=eval_every,
                                      best_model_save_path=str(run_dir), log_path=str(run_dir), deterministic=True))
    if resume_ckpt is not None:
        restore_eval_history(callbacks[-1], run_dir)
    if hp.critic_warmup and start_policy is not None:
        callbacks.append(critic_warmup_callback(hp.critic_warmup))
    remaining = total - model.num_timesteps
    start = time.perf_counter()
    if remaining > 0:
        try:
            model.learn(total_timesteps=remaining, callback=CallbackList(callbacks), progress_bar=not args.no_progress,
                        reset_num_timesteps=resume_ckpt is None, tb_log_name="run")
        except KeyboardInterrupt:
            # Keep what was trained since the last periodic checkpoint: --resume starts from here.
            model.save(run_dir / "checkpoints" / f"model_{model.num_timesteps}_steps.zip")
            raise
    wall = time.perf_counter() - start
    model.save(run_dir / "model.zip")
    # The end of the run is a checkpoint too, so --resume --timesteps N extends it from where it stopped.
    (run_dir / "checkpoints").mkdir(exist_ok=True)
    shutil.copyfile(run_dir / "model.zip", run_dir / "checkpoints" / f"model_{model.num_timesteps}_steps.zip")
    venv.close()
    with (run_dir / "training_time.txt").open("a") as f:
        f.write(f"{model.num_timesteps} timesteps, {wall:.1f} s this session, n_envs={n_envs}, device={model.device}\n")
    print(f"trained {model.num_timesteps} decisions in {wall:.0f} s; run folder {run_dir}")

    # Final evaluation on the test seeds, through the same evaluator as every baseline.
    best = run_dir / "best_model.zip"
    trained = best if best.exists() else run_dir / "model.zip"
    other = partner or "greedy"
    # The trained policy, the policy it started from (an --init), and the heuristic of its layer.
    own = [trained] + ([start_policy] if start_policy is not None else [])
    if args.view == "routing":
        specs = [f"{other}+{m}" for m in own] + [f"{other}+greedy"]
    elif args.view == "dispatch":
        specs = [f"{m}+{other}" for m in own] + [f"greedy+{other}"]
    else:
        specs = [str(m) for m in own] + ["greedy"]
    if remaining > 0:
        # Rows of an earlier session of this run describe an older checkpoint; the partner's stay valid.
        drop_records(run_dir / "evaluation.csv", controller_name(specs[0], decision_set))
    seeds = range(args.eval_seeds)
    rows = evaluate(specs, [level], seeds, run_dir / "evaluation.csv", workers=args.eval_workers, progress=not args.no_progress,
                    decision_set=decision_set)
    names = [controller_name(spec, decision_set) for spec in specs]
    rows = [r for r in rows if r["controller"] in names and r["seed"] < args.eval_seeds]
    table = write_report(
        rows, run_dir / "evaluation",
        heading=f"{args.algo} {args.view} view, level {level.name}: evaluation on seeds 0-{args.eval_seeds - 1}, "
        f"decision set {decision_set}",
        intro=f"Trained for {model.num_timesteps} decisions ({wall:.0f} s wall time this session, {n_envs} envs).",
        command=command,
        figure_title=f"{args.view} view, level {level.name}",
    )
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
