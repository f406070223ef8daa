"""The paper's ablation: every dispatcher with every router, one command.

Dispatching: the learned MADS policy, the conflict-aware heuristic, greedy; routing: the learned MAPF
policy, greedy. The six combinations are evaluated on levels 0-4 x seeds 0-49 (by default) through the
shared evaluator.

Example::

    python scripts/ablation.py --workers 2 --out results/ablation
    python scripts/ablation.py --dispatch logs/bc/dispatch.zip --routing logs/bc/routing.zip --levels 0-2 --seeds 10

Writes ``OUT.csv`` (one row per episode, appended as each finishes; a rerun skips finished episodes, so an
interrupted ablation goes on where it stopped), ``OUT.md`` (one table per metric: the six combinations x
levels, mean and 95% bootstrap CI, then the command and git revisions) and ``OUT.png`` (the four metrics
against the level, one line per combination).
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_sim_options, add_speed_profile_option, command_line, fail, interrupt_on_termination, level_option, positive_int, sim_options, with_speed_profile, write_outputs,
)
from sb3_flatland.registry import make_controller
from sb3_flatland.models import model_path

#: The paper's four metrics, in its order.
METRICS = ("success_rate", "deadlock_rate", "cancelled_rate", "arrival_delay")


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (records stay portable), else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def combinations(dispatch_model: str, routing_model: str) -> dict[str, str]:
    """``{DISPATCHER+ROUTER spec: display label}`` of the six combinations, learned ones first.

    :param dispatch_model: path of the learned MADS dispatcher (run within the dispatch guard if it was validated so).
    :param routing_model: path of the learned MAPF router.
    """
    from sb3_flatland.controllers.guarded import DISPATCH_GUARD_ATTR
    from sb3_flatland.specs import GUARD_PREFIX
    from sb3_flatland.controllers.policy import load_model

    # A dispatcher validated within the conflict-aware guard runs within it, as the maze controller runs it.
    learned = dispatch_model
    if getattr(load_model(dispatch_model), DISPATCH_GUARD_ATTR, False):
        learned = GUARD_PREFIX + dispatch_model
    dispatchers = {learned: "learned MADS", "conflict_aware": "conflict-aware", "greedy": "greedy"}
    routers = {routing_model: "learned MAPF", "greedy": "greedy"}
    return {f"{d}+{r}": f"{d_label} + {r_label}" for d, d_label in dispatchers.items() for r, r_label in routers.items()}


def main(argv: list[str] | None = None) -> int:
    interrupt_on_termination()  # SIGTERM keeps the finished episodes, like Ctrl-C

    parser = ArgumentParser(prog="ablation.py",
                            description="Evaluate {learned MADS, conflict-aware, greedy} dispatching x {learned MAPF, greedy} routing.")
    parser.add_argument("--dispatch", default=_shown(model_path("maze_paper_dispatch")), metavar="MODEL",
                        help="the learned MADS dispatcher (default: the shipped sb3_flatland/models/maze_dispatch.zip)")
    parser.add_argument("--routing", default=_shown(model_path("maze_paper_routing")), metavar="MODEL",
                        help="the learned MAPF router (default: the shipped sb3_flatland/models/maze_routing.zip)")
    parser.add_argument("--levels", nargs="+", default=["0-4"], help="level ids: 0-4, 0,2 or 0 3 (default 0-4)")
    parser.add_argument("--seeds", type=positive_int, default=50, help="seeds 0..N-1 per level (default 50)")
    add_speed_profile_option(parser)
    parser.add_argument("--workers", type=positive_int, default=2, help="parallel worker processes (default 2)")
    add_sim_options(parser, note="; records of another set are named CONTROLLER@SET", shield=False)
    parser.add_argument("--out", default="results/ablation", help="output prefix: writes OUT.csv, OUT.md, OUT.png")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    options = sim_options(parser.prog, args)
    levels = level_option(parser.prog, args.levels)
    levels = with_speed_profile(parser.prog, levels, args.speed_profile)
    for option, path in (("--dispatch", args.dispatch), ("--routing", args.routing)):
        if not (Path(path).is_file() or Path(path).with_suffix(".zip").is_file()):
            fail(parser.prog, f"{option} model {path!r} does not exist (train it with scripts/train_bc.py, or pass {option} MODEL)")

    from sb3_flatland.errors import Sb3FlatlandError

    try:
        combos = combinations(args.dispatch, args.routing)
        for spec in combos:
            make_controller(spec)  # a model of the wrong view, or no model at all, fails here
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))

    from sb3_flatland.evaluation import controller_name, evaluate
    from sb3_flatland.reporting import episode_span, labelled_summary, pivot_report, pivot_table, plot_summary

    out = Path(args.out)
    seeds = range(args.seeds)
    try:
        rows = evaluate(list(combos), levels, seeds, out.with_suffix(".csv"), workers=args.workers, progress=not args.no_progress,
                        options=options)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished episodes are kept in {out.with_suffix('.csv')} and skipped on rerun", file=sys.stderr)
        return 130

    # OUT.csv may hold more (other levels, seeds or models of earlier runs): report this ablation only.
    labels = {controller_name(spec, options): label for spec, label in combos.items()}
    level_names = {str(lv) for lv in levels}
    rows = [r for r in rows if r["controller"] in labels and str(r["level"]) in level_names and r["seed"] < args.seeds]
    order = {name: i for i, name in enumerate(labels)}
    rows.sort(key=lambda r: order[r["controller"]])
    summary = labelled_summary(rows, METRICS, labels)
    command = command_line(__file__, argv)
    header = [
        "# Ablation: dispatching x routing\n",
        f"Every dispatcher (learned MADS `{args.dispatch}`, conflict-aware, greedy) with every router (learned MAPF "
        f"`{args.routing}`, greedy) on levels {', '.join(map(str, levels))}, seeds 0-{args.seeds - 1}, decision set "
        f"{options.decision_set}. Mean over episodes with 95% bootstrap confidence interval; {episode_span(summary)} "
        f"episodes per cell. Records: `{out.with_suffix('.csv')}`.\n",
        "Combinations: " + "; ".join(f"{label} = `{name}`" for name, label in labels.items()) + ".\n",
    ]
    title = f"Ablation: mean over {args.seeds} seeds per level (95% CI)"
    write_outputs({out.with_suffix(".csv"): None,
                   out.with_suffix(".md"): pivot_report(summary, METRICS, header, command, [r.get("git_rev", "") for r in rows]),
                   out.with_suffix(".png"): lambda path: plot_summary(summary, path, title=title, lines=True)},
                  shown=pivot_table(summary, "success_rate"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
