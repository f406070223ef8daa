"""Evaluate controllers on the paper's levels: per-episode CSV, markdown summary with 95% CIs, PNG figure.

Example::

    python scripts/evaluate.py --controller greedy conflict_aware dla --levels 0-4 --seeds 50 --workers 2 --out results/baselines

Writes ``OUT.csv`` (one row per episode, appended as each finishes; a rerun skips finished
episodes), ``OUT.md`` (summary table with the command and git revision) and ``OUT.png``.
``--backend ray [--address HEAD:6379]`` runs the episodes on a Ray cluster instead of local processes.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_backend_options, add_sim_options, add_speed_profile_option, check_backend_options, command_line, fail, interrupt_on_termination, level_option, non_negative_int, positive_int, sim_options, with_speed_profile, write_outputs,
)
from sb3_flatland.registry import make_controller
from sb3_flatland.registry import descriptions


def main(argv: list[str] | None = None) -> int:
    interrupt_on_termination()  # SIGTERM keeps the finished episodes, like Ctrl-C

    parser = ArgumentParser(
        prog="evaluate.py",
        description="Evaluate controllers over levels x seeds with the shared simulator and metrics.",
        epilog="controllers: " + "; ".join(f"{k}: {v}" for k, v in descriptions().items())
        + "; DISPATCHER+ROUTER: a partner name or trained model path per layer; a monolithic model .zip",
    )
    parser.add_argument("--controller", nargs="+", default=["greedy"], metavar="NAME", help="one or several controller names")
    parser.add_argument("--levels", "--level", nargs="+", default=["0"],
                        help="level ids: 0-4, 0,2 or 0 3 (default 0), or env files saved by Flatland's RailEnvPersister "
                        "(PATH.pkl, PATH.mpk: one episode each, as saved, so with --seeds 1; records name them PATH#SHA256)")
    parser.add_argument("--seeds", type=positive_int, default=50, help="number of seeds per level (default 50)")
    add_speed_profile_option(parser)
    parser.add_argument("--seed-start", type=non_negative_int, default=0, help="first seed (default 0)")
    add_backend_options(parser, workers=1, workers_help="parallel worker processes", runs="the episodes")
    parser.add_argument("--out", default="results/evaluation", help="output prefix: writes OUT.csv, OUT.md, OUT.png")
    add_sim_options(parser, note="; records of another set are named CONTROLLER@SET")
    parser.add_argument("--trajectories", metavar="DIR",
                        help="also write every episode run as a Flatland trajectory, played by Flatland's PolicyRunner "
                        "through the adapter: DIR/EPISODE/ (event_logs/, serialised_state/EPISODE.pkl), EPISODE = "
                        "CONTROLLER_LLEVEL_sSEED; replay one with flatland-trajectory-evaluate --data-dir DIR/EPISODE "
                        "--ep-id EPISODE (docs/flatland.md)")
    parser.add_argument("--render", metavar="PATH.gif", help="also save the first episode (first controller, level, seed) as a GIF")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_backend_options(parser.prog, args)

    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.evaluation import check_shield_applies, controller_name, evaluate

    options = sim_options(parser.prog, args)
    for spec in args.controller:
        try:
            built = make_controller(spec)
        except Sb3FlatlandError as exc:
            fail(parser.prog, str(exc))
        try:
            check_shield_applies(built, options, spec)
        except ValueError as exc:
            fail(parser.prog, f"--shield: {exc}")
    levels = level_option(parser.prog, args.levels)
    files = [lv for lv in levels if isinstance(lv, str)]
    if files and args.seeds > 1:  # every seed of a file plays the same saved episode: 50 copies of one record
        fail(parser.prog, f"level file {files[0]!r} holds one episode (played as saved, whatever the seed): use --seeds 1")
    levels = with_speed_profile(parser.prog, levels, args.speed_profile)
    if args.render and not args.render.lower().endswith(".gif"):
        fail(parser.prog, f"--render path {args.render!r} must end in .gif")

    from sb3_flatland.reporting import plot_summary, summary_report

    out = Path(args.out)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    try:
        rows = evaluate(args.controller, levels, seeds, out.with_suffix(".csv"), workers=args.workers, progress=not args.no_progress,
                        options=options, backend=args.backend, address=args.address, trajectories=args.trajectories)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished episodes are kept in {out.with_suffix('.csv')} and skipped on rerun", file=sys.stderr)
        return 130
    wanted = {(controller_name(c, options), str(lv)) for c in args.controller for lv in levels}
    rows = [r for r in rows if (r["controller"], str(r["level"])) in wanted and args.seed_start <= r["seed"] < args.seed_start + args.seeds]
    summary, table, markdown = summary_report(
        rows,
        heading=f"Evaluation: {', '.join(args.controller)} on levels {', '.join(map(str, levels))}, seeds {seeds.start}-{seeds.stop - 1}"
        f", decision set {options.decision_set}" + (", shielded" if options.shield else ""),
        intro="Mean over episodes with 95% bootstrap confidence interval.",
        command=command_line(__file__, argv),
    )
    title = f"Mean over {args.seeds} seeds per level (95% CI)"
    write_outputs({out.with_suffix(".csv"): None, out.with_suffix(".md"): markdown,
                   out.with_suffix(".png"): lambda path: plot_summary(summary, path, title=title)}, shown=table)

    if args.render:
        from sb3_flatland.rendering import render_episode

        m = render_episode(make_controller(args.controller[0]), levels[0], seeds.start, args.render,
                           options=options)
        print(f"rendered {args.controller[0]} on level {levels[0]} seed {seeds.start} to {args.render} (success {m.success_rate:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
