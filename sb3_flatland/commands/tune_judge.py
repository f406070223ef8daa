"""Choose a saved judge's release threshold and margin per level on validation seeds (see
sb3_flatland.training.judge_tuning).

Usage::

    python scripts/tune_judge.py --judge results/judge/greedy_advantage/best.judge --router greedy --levels 0-4 \\
        --shield --out logs/judge_tuning/greedy

The run folder holds every episode played (rerunning the same command resumes), ``tuned.judge`` and
``settings.md`` / ``settings.png``. Evaluate the tuned judge as a dispatcher part:
``--controller logs/judge_tuning/greedy/tuned.judge+greedy``.
"""

from __future__ import annotations

import sys

from sb3_flatland.cli import (
    ArgumentParser, Sb3FlatlandError, add_backend_options, add_sim_options, add_speed_profile_option,
    check_backend_options, command_line, fail, interrupt_on_termination, level_option, positive_int, probability,
    sim_options, with_speed_profile,
)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="tune_judge.py", description=__doc__.split("\n")[0])
    parser.add_argument("--judge", required=True, help="the saved judge to tune (a .judge file)")
    parser.add_argument("--router", default="greedy", help="the routing part it dispatches for (a partner name or a "
                        "routing model .zip; default greedy)")
    parser.add_argument("--levels", nargs="+", default=["0-4"], help="levels to tune on; each keys its setting by its "
                        "train count (default 0-4)")
    add_speed_profile_option(parser)
    add_sim_options(parser)
    parser.add_argument("--validation-seeds", type=positive_int, default=50,
                        help="validation seeds per level (900, 901, ...; default 50)")
    parser.add_argument("--thresholds", type=probability, nargs="+", default=[0.3, 0.4, 0.5, 0.6],
                        help="the release thresholds tried")
    parser.add_argument("--margins", type=probability, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 1.0],
                        help="the margins tried (1: the conflict-aware rule's answers)")
    add_backend_options(parser, 1, "episode worker processes", "the episodes")
    parser.add_argument("--out", required=True, help="the run folder (rerun the command to resume)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    levels = with_speed_profile(parser.prog, level_option(parser.prog, args.levels), args.speed_profile)
    options = sim_options(parser.prog, args)
    check_backend_options(parser.prog, args, connect=True)
    from sb3_flatland.training.judge_tuning import JudgeTuning, TuningConfig

    try:
        config = TuningConfig(judge=args.judge, router=args.router, levels=tuple(str(lv) for lv in levels),
                              validation_seeds=args.validation_seeds, thresholds=tuple(args.thresholds),
                              margins=tuple(args.margins), decision_set=options.decision_set, shield=options.shield)
        interrupt_on_termination()
        tuned = JudgeTuning(config, args.out, args.workers, args.backend, not args.no_progress,
                            command_line("tune_judge.py", argv)).run()
    except (Sb3FlatlandError, ValueError) as exc:
        fail(parser.prog, str(exc))
    print((tuned.parent / "settings.md").read_text().split("## Chosen\n\n", 1)[1].split("\n\n- command")[0])
    print(f"tuned judge: {tuned} (settings: {tuned.parent / 'settings.md'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
