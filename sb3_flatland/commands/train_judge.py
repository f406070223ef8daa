"""Train a judge dispatcher on its own shielded roll-outs behind a router (see sb3_flatland.training.judge).

Usage::

    python scripts/train_judge.py --router greedy --levels 1-4 --shield --out logs/judge/greedy_1

The run folder holds every round's judge, ``best.judge`` and the validation curve; rerunning the same command
resumes an interrupted run. Evaluate the judge as a dispatcher part: ``--controller logs/judge/greedy_1/best.judge+greedy``.
"""

from __future__ import annotations

import sys

from sb3_flatland.cli import (
    ArgumentParser, Sb3FlatlandError, add_backend_options, add_sim_options, add_speed_profile_option,
    check_backend_options, command_line, fail, interrupt_on_termination, level_option, non_negative_int, positive_int,
    probability, sim_options, with_speed_profile,
)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="train_judge.py", description=__doc__.split("\n")[0])
    parser.add_argument("--router", default="greedy", help="the routing part it dispatches for (a partner name or a "
                        "routing model .zip; default greedy)")
    parser.add_argument("--levels", nargs="+", default=["1-4"], help="levels of the roll-outs and the validation")
    add_speed_profile_option(parser)
    add_sim_options(parser)
    parser.add_argument("--rounds", type=positive_int, default=4, help="roll-out / fit / threshold rounds (default 4)")
    parser.add_argument("--episodes", type=positive_int, default=30, help="roll-out episodes per level and round (default 30)")
    parser.add_argument("--explore", type=probability, default=0.1,
                        help="probability of releasing a train the judge would hold, in the roll-outs (default 0.1)")
    parser.add_argument("--label", choices=["arrival", "advantage"], default="arrival",
                        help="arrival: whether the released train arrived (default); advantage: whether releasing it "
                        "delivered more trains than holding it, the episode played on both ways")
    parser.add_argument("--samples", type=positive_int, default=20,
                        help="with --label advantage: decisions per roll-out episode played on both ways (default 20)")
    parser.add_argument("--validation-seeds", type=positive_int, default=10,
                        help="validation seeds per level (900, 901, ...) for the threshold (default 10)")
    parser.add_argument("--thresholds", type=probability, nargs="+", default=[0.3, 0.4, 0.5, 0.6, 0.7, 0.8],
                        help="the release thresholds tried on the validation seeds")
    parser.add_argument("--margins", type=probability, nargs="+", default=[0.0],
                        help="how sure the judge must be to overrule the conflict-aware rule, the values tried on the "
                        "validation seeds (default 0: the judge alone)")
    parser.add_argument("--epochs", type=positive_int, default=30)
    parser.add_argument("--seed", type=non_negative_int, default=0)
    add_backend_options(parser, 1, "roll-out worker processes", "the roll-outs")
    parser.add_argument("--out", required=True, help="the run folder (rerun the command to resume)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    levels = with_speed_profile(parser.prog, level_option(parser.prog, args.levels), args.speed_profile)
    options = sim_options(parser.prog, args)
    check_backend_options(parser.prog, args, connect=True)
    from sb3_flatland.training.judge import JudgeConfig, JudgeRun

    try:
        config = JudgeConfig(router=args.router, levels=tuple(str(lv) for lv in levels), rounds=args.rounds,
                             episodes=args.episodes, explore=args.explore, validation_seeds=args.validation_seeds,
                             thresholds=tuple(args.thresholds), margins=tuple(args.margins), epochs=args.epochs, seed=args.seed,
                             decision_set=options.decision_set, shield=options.shield, label=args.label,
                             samples=args.samples)
        interrupt_on_termination()
        best = JudgeRun(config, args.out, args.workers, args.backend, not args.no_progress,
                        command_line("train_judge.py", argv)).run()
    except (Sb3FlatlandError, ValueError) as exc:
        fail(parser.prog, str(exc))
    print(f"best judge: {best} (curve: {best.parent / 'curve.csv'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
