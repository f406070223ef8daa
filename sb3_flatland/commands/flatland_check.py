"""Check our evaluation against Flatland's own runner: each controller on each (level, seed) played by
``scripts/evaluate.py``'s runner and by Flatland's ``PolicyRunner`` through the adapter, the trajectory replayed by
Flatland's ``TrajectoryEvaluator``, every metric compared (:mod:`sb3_flatland.analysis.flatland_runner`).

Example::

    python scripts/flatland_check.py --controller greedy conflict_aware pp_decisions greedy+sb3_flatland/models/maze_routing.zip --levels 0-4 --seeds 5 --workers 2 --out results/flatland_runner

Writes ``OUT.md`` (the table, the command and the git revision), and with ``--csv PATH`` one row per episode and side
with every metric (not in results/ by default: its ``*.csv`` files are per-episode records that tests re-run). Exit code
1 when any episode's metrics differ.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_sim_options, command_line, fail, level_option, non_negative_int, positive_int, sim_options,
    write_outputs,
)
from sb3_flatland.registry import make_controller


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="flatland_check.py",
                            description="Play controllers by our evaluator and by Flatland's PolicyRunner through the "
                            "adapter, replay with Flatland's TrajectoryEvaluator, compare every metric.")
    parser.add_argument("--controller", nargs="+", default=["greedy"], metavar="SPEC", help="controller specs (default greedy)")
    parser.add_argument("--levels", "--level", nargs="+", default=["0"],
                        help="level ids: 0-4, 0,2 or 0 3 (default 0), or env files saved by RailEnvPersister")
    parser.add_argument("--seeds", type=positive_int, default=5, help="seeds per level (default 5)")
    parser.add_argument("--seed-start", type=non_negative_int, default=0, help="first seed (default 0)")
    parser.add_argument("--workers", type=positive_int, default=1, help="parallel worker processes (default 1)")
    parser.add_argument("--out", default="results/flatland_runner", help="output prefix: writes OUT.md")
    parser.add_argument("--csv", metavar="PATH", help="also write every episode's metrics, both sides, to PATH")
    add_sim_options(parser, decision_set=False)
    args = parser.parse_args(argv)

    from sb3_flatland.analysis.flatland_runner import COMPARED, compare_task, runner_report
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.levels import get_level
    from sb3_flatland.parallel import init_worker, run_tasks
    from sb3_flatland.reporting import git_revision

    options = sim_options(parser.prog, args)
    for spec in args.controller:
        try:
            make_controller(spec)
        except Sb3FlatlandError as exc:
            fail(parser.prog, str(exc))
    levels = level_option(parser.prog, args.levels)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    tasks = [(spec, lv, seed, options) for lv in levels for spec in args.controller for seed in seeds]
    try:
        rows = list(run_tasks(compare_task, tasks, args.workers, initializer=init_worker,
                              order=lambda t: -get_level(t[1]).n_trains))
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    key = {(c, str(lv), s): i for i, (c, lv, s, _) in enumerate(tasks)}
    rows.sort(key=lambda r: key.get((r["controller"].split("@")[0], r["level"], r["seed"]), 0))
    out = Path(args.out)

    def write_csv(path: Path) -> None:
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["controller", "level", "seed", "side", *COMPARED])
            writer.writeheader()
            for r in rows:
                for side in ("ours", "flatland"):
                    writer.writerow({"controller": r["controller"], "level": r["level"], "seed": r["seed"], "side": side,
                                     **r[side]})

    markdown = runner_report(rows, command_line(__file__, argv), git_revision())
    outputs = {Path(args.csv): write_csv} if args.csv else {}
    write_outputs({**outputs, out.with_suffix(".md"): markdown},
                  shown="\n".join(line for line in markdown.splitlines() if line.startswith("|")))
    return 1 if any(r["differ"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
