"""Optuna studies: the paper's activation x width grid of the MADS / MAPF networks, and MaskablePPO tuning.

Examples::

    python scripts/tune.py --target mapf --sampler grid --n-trials 6 --study-name mapf_grid      # BC, 2 x 3 grid
    python scripts/tune.py --target routing-ppo --sampler tpe --n-trials 12 --study-name routing_tpe --n-jobs 2
    python scripts/tune.py --target routing-ppo --sampler tpe --n-trials 4 --study-name routing_tpe  # 4 more trials
    python scripts/tune.py ... --storage postgresql://user:pass@host/optuna    # many machines, one study

The default storage is the journal file ``results/optuna/{study}.journal`` (no server). Outputs go to
``--out`` (default ``results/optuna/{study}``): ``_trials.csv``, ``_history.png``, ``_importance.png``,
``_best.yml`` (a ``zoo_configs`` block) and, for the grid, ``_grid.md``.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_speed_profile_option, command_line, fail, interrupt_on_termination, non_negative_int, positive_int,
    with_speed_profile,
)

ROOT = Path(__file__).resolve().parents[2]  # the repository of an editable install


def build_parser() -> ArgumentParser:
    from sb3_flatland.tuning.spaces import SAMPLERS, TARGETS

    p = ArgumentParser(prog="tune.py", description="Optuna studies of the MADS/MAPF networks (BC) and of MaskablePPO.")
    p.add_argument("--target", required=True, help=f"what to tune: {', '.join(TARGETS)}")
    p.add_argument("--sampler", default="tpe", help=f"{', '.join(SAMPLERS)} (default tpe; grid: mads and mapf only)")
    p.add_argument("--n-trials", type=non_negative_int, default=6,
                   help="trials to add to the study (default 6; 0: only rewrite the outputs of an existing study)")
    p.add_argument("--storage", help="an Optuna RDB URL (sqlite:///x.db, postgresql://...); default the journal file "
                   "results/optuna/STUDY.journal")
    p.add_argument("--study-name", help="study name (default TARGET_SAMPLER); the same name and storage resume it")
    p.add_argument("--n-jobs", type=positive_int, default=1, help="worker processes sharing the study (default 1)")
    p.add_argument("--level", default="1", help="level of training and validation (default 1)")
    add_speed_profile_option(p)
    p.add_argument("--val-seeds", type=positive_int, default=6, help="validation seeds 900, 901, ... per evaluation (default 6)")
    p.add_argument("--episodes", type=positive_int, default=6, help="BC targets: episodes of the fixed dataset (default 6)")
    p.add_argument("--epochs", type=positive_int, default=15, help="BC targets: maximum epochs per trial (default 15)")
    p.add_argument("--repeats", type=positive_int, default=1,
                   help="BC targets: network seeds per activation x width cell (default 1)")
    p.add_argument("--bc-conf", default=str(ROOT / "zoo_configs" / "bc.yml"),
                   help="BC targets clone with the bc settings of this file's routing (mapf) or dispatch (mads) stage")
    p.add_argument("--timesteps", type=positive_int, default=20_000, help="PPO targets: decisions per trial (default 20000)")
    p.add_argument("--eval-every", type=positive_int, default=5_000,
                   help="PPO targets: decisions between validation evaluations, each fed to the median pruner (default 5000)")
    p.add_argument("--partner", default="greedy", help="PPO targets: the other layer's controller (default greedy)")
    p.add_argument("--ppo-conf", default=str(ROOT / "zoo_configs" / "maskable_ppo.yml"),
                   help="PPO targets: trials take what they do not search (policy, n_envs, reward, action_prior) from "
                   "this file's section of their view, and a new study's first trial is the section's own values")
    p.add_argument("--root", default=str(ROOT / "results" / "optuna"), help="folder of the journal storage and outputs")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    p.add_argument("--out", help="output prefix (default ROOT/STUDY)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def stage_bc(prog: str, conf: str, target: str) -> dict:
    """The ``bc`` block of the imitation stage that trains ``target``'s layer (one line and exit 2 if unreadable)."""
    import yaml

    from sb3_flatland.tuning.spaces import TARGET_VIEW

    try:
        return dict((yaml.safe_load(Path(conf).read_text()) or {})[TARGET_VIEW[target]].get("bc") or {})
    except (OSError, yaml.YAMLError, KeyError, AttributeError) as exc:
        fail(prog, f"--bc-conf {conf!r}: no readable {TARGET_VIEW[target]} stage ({type(exc).__name__})")


def main(argv: list[str] | None = None) -> int:
    interrupt_on_termination()
    parser = build_parser()
    args = parser.parse_args(argv)
    argv_used = argv if argv is not None else sys.argv[1:]
    prog = parser.prog
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.levels import get_level
    from sb3_flatland.reporting import git_revision
    from sb3_flatland.tuning.objectives import BCObjective, objective_for
    from sb3_flatland.training.sb3 import load_hyperparams
    from sb3_flatland.tuning.spaces import TARGET_VIEW, TuneError, check, config_params, is_bc
    from sb3_flatland.tuning.study import open_study, run_study, storage_for, study_exists, write_outputs

    name = args.study_name or f"{args.target}_{args.sampler}"
    root = Path(args.root)
    try:
        check(args.target, args.sampler)
        level = get_level(with_speed_profile(prog, [args.level], args.speed_profile)[0]).name
        if args.repeats > 1 and not is_bc(args.target):
            raise TuneError(f"--repeats repeats the cells of a BC target (mads, mapf); {args.target!r} has none")
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    level = int(level) if str(level).isdigit() else level
    options = {"target": args.target, "trial_dir": str(root / f"{name}_trials"), "level": level, "val_seeds": args.val_seeds}
    if is_bc(args.target):
        data = root / "data" / f"{TARGET_VIEW[args.target]}_L{level}_{args.episodes}"
        options.update(dataset_dir=str(data), episodes=args.episodes, repeats=args.repeats, bc={**stage_bc(prog, args.bc_conf, args.target), "epochs": args.epochs})
        first, config = None, {}
    else:
        options.update(n_timesteps=args.timesteps, eval_every=args.eval_every, partner=args.partner, ppo_conf=args.ppo_conf)
        try:
            section = load_hyperparams(args.ppo_conf, TARGET_VIEW[args.target], "maskable_ppo").raw
        except Sb3FlatlandError as exc:
            fail(prog, str(exc))
        first, config = config_params(args.target, section), {"config": section}
    # What a trial's score depends on besides its parameters: a study resumes only under the same settings.
    settings = {k: v for k, v in options.items() if k not in ("target", "trial_dir", "dataset_dir", "ppo_conf")} | config
    try:
        # Open the storage only where a study may already be (an absent journal file is not created here).
        storage = storage_for(args.storage, name, root) if args.storage or (root / f"{name}.journal").exists() else None
        exists = storage is not None and study_exists(storage, name)
        if args.n_trials == 0 and not exists:
            raise TuneError(f"study {name!r} does not exist in {args.storage or root / (name + '.journal')}: "
                            f"--n-trials 0 has no outputs to rewrite")
        if exists:
            study = open_study(name, args.target, args.sampler, storage, args.seed, settings, args.repeats)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    root.mkdir(parents=True, exist_ok=True)
    with (root / f"{name}_command.txt").open("a") as f:
        f.write(command_line(__file__, argv_used) + "\n")
    start = time.perf_counter()
    try:
        if args.n_trials:  # 0: the study as it is, outputs only
            objective = objective_for(**options)
            if isinstance(objective, BCObjective):
                print(f"the fixed dataset: {options['dataset_dir']}")
                objective.prepare(progress=not args.no_progress)
            study = run_study(name, args.target, args.sampler, functools.partial(objective_for, **options), args.n_trials,
                              storage_url=args.storage, root=root, n_jobs=args.n_jobs, seed=args.seed,
                              progress=not args.no_progress, settings=settings, first_params=first, repeats=args.repeats)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    except KeyboardInterrupt:
        print("\ninterrupted: finished trials are kept in the study; rerun the same command to add more", file=sys.stderr)
        return 130
    wall = time.perf_counter() - start
    if args.n_trials:
        with (root / f"{name}_wall_time.txt").open("a") as f:
            f.write(f"{args.n_trials} trials added in {wall:.1f} s, n_jobs={args.n_jobs}, git revision {git_revision()}\n")
    out = Path(args.out) if args.out else root / name
    provenance = "".join(f"- {label}:\n\n```\n{(root / f'{name}_{file}').read_text()}```\n"
                         for label, file in (("commands", "command.txt"), ("wall time per session", "wall_time.txt")))
    written = write_outputs(study, out, args.target, provenance, trial_dir=options["trial_dir"])
    import optuna

    states = [t.state for t in study.trials]
    print(f"study {name!r}: {len(states)} trials ({states.count(optuna.trial.TrialState.COMPLETE)} complete, "
          f"{states.count(optuna.trial.TrialState.PRUNED)} pruned) in {wall:.0f} s this session")
    if "best" in written:
        print(written["best"].read_text())
    print("wrote " + ", ".join(str(p) for p in written.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
