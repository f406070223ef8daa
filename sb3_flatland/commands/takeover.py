"""Take-overs: one controller starts each episode, others finish it from the state it left.

Example::

    python scripts/takeover.py --first greedy --at 0.1 0.25 --then pp_decisions conflict_aware --levels 3 4 \\
        --seeds 50 --shield --workers 2 --out results/takeover

FIRST answers the decisions until FRACTION of each episode's T_max; then every THEN is reset on the live simulator,
in the state FIRST left (the same state for each: one snapshot, restored), and plays to the end
(:func:`sb3_flatland.evaluation.takeover_episodes`). Writes ``OUT.csv`` (one record per episode and THEN, named
``FIRST>PCT%>THEN[@OPTIONS]``, appended as each finishes; a rerun skips finished ones), ``OUT.md`` (a table with 95%
CIs, the command and git revision) and ``OUT.png``. A controller that cannot take part (a Flatland-level one: ``dla``,
``pp``) is one error line and exit 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_backend_options, add_sim_options, add_speed_profile_option, check_backend_options, command_line,
    fail, interrupt_on_termination, level_option, non_negative_int, positive_int, sim_options, with_speed_profile,
    write_outputs,
)


def main(argv: list[str] | None = None) -> int:
    interrupt_on_termination()  # SIGTERM keeps the finished episodes, like Ctrl-C

    parser = ArgumentParser(prog="takeover.py",
                            description="Controllers taking over episodes another controller started.")
    parser.add_argument("--first", required=True, metavar="SPEC", help="the controller that starts every episode")
    parser.add_argument("--at", nargs="+", type=float, required=True, metavar="FRACTION",
                        help="hand-over points: shares of each episode's T_max, strictly between 0 and 1 (e.g. 0.1 0.25)")
    parser.add_argument("--then", nargs="+", required=True, metavar="SPEC",
                        help="the controllers that take over, each from the same state")
    parser.add_argument("--levels", nargs="+", default=["4"], help="level ids: 0-4, 0,2 or 3 4 (default 4)")
    add_speed_profile_option(parser)
    parser.add_argument("--seeds", type=positive_int, default=50, help="number of seeds per level (default 50)")
    parser.add_argument("--seed-start", type=non_negative_int, default=0, help="first seed (default 0, the test seeds)")
    add_backend_options(parser, workers=1, workers_help="parallel worker processes", runs="the episodes")
    parser.add_argument("--out", default="results/takeover", help="output prefix: writes OUT.csv, OUT.md, OUT.png")
    add_sim_options(parser, note="; records of another set are named ...@SET")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_backend_options(parser.prog, args)

    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.evaluation import check_fraction, check_takeover, controller_name, evaluate_takeovers, takeover_spec

    options = sim_options(parser.prog, args)
    levels = with_speed_profile(parser.prog, level_option(parser.prog, args.levels), args.speed_profile)
    try:
        check_takeover(args.first, args.at, args.then, options)
        fractions = list(dict.fromkeys(check_fraction(f) for f in args.at))
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))

    from sb3_flatland.reporting import plot_summary, summary_report

    out = Path(args.out)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    try:
        rows = evaluate_takeovers(args.first, fractions, args.then, levels, seeds, out.with_suffix(".csv"),
                                  workers=args.workers, progress=not args.no_progress, options=options,
                                  backend=args.backend, address=args.address)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished episodes are kept in {out.with_suffix('.csv')} and skipped on rerun", file=sys.stderr)
        return 130
    # This run's rows only (the file may hold others), in the order of the options: by fraction, then THEN.
    names = [controller_name(takeover_spec(args.first, f, t), options) for f in fractions for t in args.then]
    wanted = {(name, str(lv)) for name in names for lv in levels}
    rows = [r for r in rows if (r["controller"], str(r["level"])) in wanted and r["seed"] in seeds]
    rank = {name: i for i, name in enumerate(names)}
    rows.sort(key=lambda r: (rank[r["controller"]], r["seed"]))
    at = ", ".join(f"{f:g}" for f in fractions)
    summary, table, markdown = summary_report(
        rows,
        heading=f"Take-over: {', '.join(args.then)} after {args.first} (at {at} of T_max) on levels "
        f"{', '.join(map(str, levels))}, seeds {seeds.start}-{seeds.stop - 1}, decision set {options.decision_set}"
        + (", shielded" if options.shield else ""),
        intro=f"`{args.first}` answers every decision until the fraction of each episode's T_max (the first timestep at "
        "or after it with a decision pending); then each controller after `>` is reset on the live simulator in the "
        "state it left (the same state for each, restored from one snapshot) and plays to the end. Records are named "
        "`FIRST>PCT%>THEN`; the metrics are the whole episode's. Mean over episodes with 95% bootstrap confidence "
        f"interval. Records: `{out.with_suffix('.csv')}`.",
        command=command_line(__file__, argv),
    )
    title = f"{args.first} then others, mean over {args.seeds} seeds per level (95% CI)"
    write_outputs({out.with_suffix(".csv"): None, out.with_suffix(".md"): markdown,
                   out.with_suffix(".png"): lambda path: plot_summary(summary, path, title=title)}, shown=table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
