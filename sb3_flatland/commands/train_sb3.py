"""Train a view with MaskablePPO (or PPO) and evaluate the result with the shared evaluator.

Examples::

    python scripts/train_sb3.py --algo maskable_ppo --view routing --level 1 --partner greedy
    python scripts/train_sb3.py --view dispatch --partner logs/maskable_ppo/routing_1/best_model.zip   # hierarchical
    python scripts/train_sb3.py --resume logs/maskable_ppo/routing_1                                   # continue a run
    python scripts/train_sb3.py --view routing --init sb3_flatland/models/maze_routing.zip             # fine-tune a cloned policy
    python scripts/train_sb3.py --view routing --partner greedy --init pp_decisions                   # clone an expert first
    python scripts/train_sb3.py --view routing --mapf-layout plan --init rescheduler --shield          # a router reading the plan

Hyper-parameters come from ``--conf`` (rl-zoo3 layout: one section per view). Runs live in
``logs/{algo}/{view}_{N}/`` with the model, config, command, checkpoints and TensorBoard logs. The run itself is
:class:`sb3_flatland.training.experiment.SB3Run`; this module parses the options into it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_speed_profile_option, command_line, fail, interrupt_on_termination, level_id_or_file, non_negative_int,
    positive_int, with_speed_profile,
)

ROOT = Path(__file__).resolve().parents[2]  # the repository of an editable install


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="train_sb3.py", description="Train a dispatch, routing, monolithic or timestep view with SB3.")
    p.add_argument("--algo", default="maskable_ppo", help="maskable_ppo (default) or ppo (no masks, for comparison)")
    p.add_argument("--view", default="routing", help="routing (default), dispatch, monolithic or timestep (the joint student)")
    p.add_argument("--level", type=level_id_or_file, default=1,
                   help="training level 0-4 (default 1), or an env file saved by Flatland's RailEnvPersister (.pkl, .mpk)")
    add_speed_profile_option(p)
    p.add_argument("--timesteps", type=positive_int, help="total decisions to train on (default: the config's n_timesteps)")
    p.add_argument("--partner", help="the other layer: a heuristic name or a trained model path (default: greedy)")
    p.add_argument("--decision-set", metavar="SET",
                   help="where on-map trains are asked: signals, single_signals, decision_points or every_cell (default: the config's "
                   "env_kwargs, else signals); a resumed run must keep the set its checkpoint was trained under")
    p.add_argument("--mapf-layout", metavar="LAYOUT",
                   help="the routing observation's MAPF layout: paper, look_through or plan (look_through plus the "
                   "rescheduler's plan for the deciding train, run beside the router; observations/mapf.py). Default: "
                   "the config's env_kwargs; a run from --init MODEL or --resume keeps its model's layout")
    p.add_argument("--shield", action="store_true",
                   help="train and evaluate under the shield (sim/shield.py: moves onto track an oncoming train will use "
                   "are masked); a resumed run keeps its own setting")
    p.add_argument("--credit", choices=("global", "train"),
                   help="the reward's credit: global (every decision is paid the global reward) or train (each train's "
                   "decisions its own terms plus the config's global_share; MaskablePPO with one chain per train, "
                   "training/train_credit.py). Default: the config's env_kwargs reward (global)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="training seed (default 0)")
    p.add_argument("--n-envs", type=positive_int, help="parallel envs (default: the config's n_envs)")
    p.add_argument("--vec-env", default="dummy", help="dummy (default) or subproc")
    p.add_argument("--eval-freq", type=positive_int,
                   help="decisions between validations on the validation seeds (default: the config's eval_freq)")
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
    from sb3_flatland.training.experiment import RESUMED_SETTINGS, SB3Run

    if args.init and args.resume:
        # A resumed run continues its own checkpoint; the weights it started from are in its config.yml.
        fail(parser.prog, "--init starts a new run and cannot be combined with --resume")
    settings = vars(args)
    settings["level"] = with_speed_profile(parser.prog, [args.level], settings.pop("speed_profile"))[0]
    run = SB3Run(**settings, command=command_line(__file__, argv_used))
    try:
        if args.resume:
            # The settings given again on the command line win over the run's config.yml.
            run.resume_from(args.resume, given={k for k in RESUMED_SETTINGS if f"--{k.replace('_', '-')}" in argv_used})
        run.check()
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    try:
        print(run.run())
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    except KeyboardInterrupt:
        print("\ninterrupted: the latest checkpoint is kept; continue with --resume RUN_DIR", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
