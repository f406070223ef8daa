"""How well controllers survive actions that are not their own: metrics against the probability of a foreign answer.

Example::

    python scripts/expert_robustness.py --controller pp_decisions pp_decisions_full_replan conflict_aware --levels 2-4 \\
        --epsilons 0 0.02 0.05 --by-kind-at 0.02 --seeds 50 --workers 2 --out results/expert_robustness

Every decision with a choice is, with probability EPSILON, answered by another allowed action (``--mode flip``)
or by any allowed action (``--mode random``), on ``--layers`` both, dispatch or routing
(:mod:`sb3_flatland.controllers.perturbed`); ``--by-kind`` adds, for every epsilon > 0, one row per kind of
replacement (delay, go, deviate) with only replacements of that kind. Writes ``OUT.csv`` (per-episode records,
appended as episodes finish: a rerun skips the finished ones), ``OUT.md`` (success, deadlock and cancelled rate
with 95% CIs per controller, kind, level and epsilon, with the command and git revision) and ``OUT.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_sim_options, add_speed_profile_option, command_line, fail, non_negative_int, positive_int, sim_options, with_speed_profile, write_outputs,
)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="expert_robustness.py", description="Metrics against the probability of a foreign answer.")
    parser.add_argument("--controller", nargs="+", required=True, help="controller specs (decision-level)")
    parser.add_argument("--levels", nargs="+", default=["2"], help="levels, e.g. 2 3 or 2-4 (default 2)")
    add_speed_profile_option(parser)
    parser.add_argument("--epsilons", nargs="+", type=float, default=[0.0, 0.02, 0.05, 0.1],
                        help="probabilities of a foreign answer per decision with a choice (default 0 0.02 0.05 0.1)")
    parser.add_argument("--mode", default="flip", help="flip (another allowed action, default) or random (any allowed action)")
    parser.add_argument("--layers", default="both", help="both (default), dispatch or routing: whose answers are replaced")
    parser.add_argument("--by-kind", action="store_true", help="also one row per kind of replacement (delay, go, deviate)")
    parser.add_argument("--by-kind-at", nargs="+", type=float, default=None, metavar="EPS",
                        help="like --by-kind, but only at these epsilons (e.g. 0.02)")
    parser.add_argument("--seeds", type=positive_int, default=10, help="seeds per level (default 10)")
    parser.add_argument("--seed-start", type=non_negative_int, default=0, help="first seed (default 0, the test seeds)")
    parser.add_argument("--workers", type=positive_int, default=1, help="processes (default 1)")
    parser.add_argument("--out", default="results/expert_robustness", help="output prefix: OUT.csv, OUT.md, OUT.png")
    add_sim_options(parser, decision_set=False)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    from sb3_flatland.analysis.robustness import plot_robustness, robustness_specs, robustness_summary, robustness_table
    from sb3_flatland.cli import level_option
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.evaluation import evaluate, split_controller_name
    from sb3_flatland.reporting import provenance

    options = sim_options(parser.prog, args)
    levels = level_option(parser.prog, args.levels)
    levels = with_speed_profile(parser.prog, levels, args.speed_profile)
    try:
        specs = robustness_specs(args.controller, args.epsilons, args.mode, args.layers,
                                 True if args.by_kind else (args.by_kind_at or False))
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    try:
        rows = evaluate([s["spec"] for s in specs], levels, seeds, out.with_suffix(".csv"), workers=args.workers,
                        progress=not args.no_progress, options=options)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished episodes are kept in {out.with_suffix('.csv')} and skipped on rerun", file=sys.stderr)
        return 130
    wanted = {str(lv) for lv in levels}
    rows = [r for r in rows if str(r["level"]) in wanted and args.seed_start <= int(r["seed"]) < args.seed_start + args.seeds]
    # Records are named by spec and simulator options; keep this run's options and summarise by spec.
    named = [(split_controller_name(r["controller"]), r) for r in rows]
    rows = [{**r, "controller": spec} for (spec, named_options), r in named if named_options.shield == options.shield]
    if options.shield:
        for s in specs:
            s["controller"] += "@shield"
    summary = robustness_summary(rows, specs)
    table = robustness_table(summary)
    shielded = ", shielded" if options.shield else ""
    markdown = (
        f"# Robustness to foreign answers ({args.mode}, layers {args.layers}{shielded})\n\n"
        f"With probability epsilon, a decision with a choice is answered by {'another' if args.mode == 'flip' else 'any'} "
        "allowed action instead of the controller's (`perturbed(EPS,MODE,LAYERS[,KIND]):CONTROLLER`); 'foreign "
        "answers' names the kinds of replacement allowed. Mean over episodes with 95% bootstrap CI; seeds "
        f"{seeds.start}-{seeds.stop - 1}. Records: `{out.with_suffix('.csv')}`.\n\n{table}\n\n"
        f"{provenance(command_line(__file__, argv), [r.get('git_rev', '') for r in rows])}\n")
    title = f"foreign answers ({args.mode}, layers {args.layers}{shielded})"
    write_outputs({out.with_suffix(".csv"): None, out.with_suffix(".png"): lambda path: plot_robustness(summary, path, title=title),
                   out.with_suffix(".md"): markdown}, shown=table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
