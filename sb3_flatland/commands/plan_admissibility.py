"""How often the shield masks a planner's own moves: the planner shielded, with and without the shield's rule.

Example::

    python scripts/plan_admissibility.py --controller pp_decisions pp_decisions_admissible --levels 4 160 \\
        --seeds 2 --seed-start 900 --out results/plan_admissibility

Plays every (controller, level, seed) under the shield (and, with ``--unshielded``, the first controller without
it) and counts the decisions where the plan moved a train and the shield masked the move
(``PPDecisionController.masked_moves``; 0 is what a plan within the shield's rule achieves). Levels are the paper's
ids or the two larger networks of the bench and the rescheduler issue: ``160`` (160 trains, 50 x 50, 10 cities) and
``320`` (320 trains, 70 x 70, 20 cities). Writes ``OUT.csv`` (one row per episode, appended as each finishes; a
rerun skips finished ones) and ``OUT.md`` (means per controller and level, the command and revision).
"""

from __future__ import annotations

import csv
import sys
import time
import warnings
from pathlib import Path

from sb3_flatland.cli import ArgumentParser, command_line, fail, non_negative_int, positive_int, write_outputs
from sb3_flatland.levels import SCALE_LEVELS, get_level
from sb3_flatland.registry import make_controller

FIELDS = ["controller", "level", "seed", "shield", "success_rate", "cancelled_rate", "stuck_rate", "deadlock_rate",
          "planned_moves_masked", "n_shield_holds", "wall_time_s", "git_rev"]


def _level(name: str):
    return SCALE_LEVELS[name] if name in SCALE_LEVELS else get_level(name)


def play(spec: str, level: str, seed: int, shield: bool) -> dict:
    """One episode: its metrics and the planner's masked moves."""
    from sb3_flatland.evaluation import run_episode
    from sb3_flatland.levels import make_env
    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.sim.simulator import Simulator

    controller = make_controller(spec)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(make_env(_level(level), seed), options=SimOptions(shield=shield))
        m = run_episode(controller, sim)
    return {"controller": spec, "level": level, "seed": seed, "shield": int(shield), "success_rate": m.success_rate,
            "cancelled_rate": m.cancelled_rate, "stuck_rate": m.stuck_rate, "deadlock_rate": m.deadlock_rate,
            "planned_moves_masked": controller.masked_moves, "n_shield_holds": m.n_shield_holds,
            "wall_time_s": round(time.perf_counter() - start, 2)}


def _task(task: tuple) -> dict:
    return play(*task)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="plan_admissibility.py", description="How often the shield masks a planner's moves.")
    parser.add_argument("--controller", nargs="+", default=["pp_decisions", "pp_decisions_admissible"])
    parser.add_argument("--levels", nargs="+", default=["4"], help=f"level ids 0-4 or {', '.join(SCALE_LEVELS)}")
    parser.add_argument("--seeds", type=positive_int, default=2)
    parser.add_argument("--seed-start", type=non_negative_int, default=900)
    parser.add_argument("--unshielded", action="store_true", help="also the first controller without the shield")
    parser.add_argument("--workers", type=positive_int, default=1)
    parser.add_argument("--out", default="results/plan_admissibility")
    args = parser.parse_args(argv)

    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.parallel import init_worker, run_tasks
    from sb3_flatland.reporting import git_revision, provenance

    from sb3_flatland.controllers.pp_decisions import PPDecisionController

    for spec in args.controller:
        try:
            planner = make_controller(spec)
        except Sb3FlatlandError as exc:
            fail(parser.prog, str(exc))
        if not isinstance(planner, PPDecisionController):
            fail(parser.prog, f"{spec!r} is not a planner answering decisions (pp_decisions, pp_decisions_admissible)")
    for lv in args.levels:
        try:
            _level(lv)
        except Sb3FlatlandError as exc:
            fail(parser.prog, str(exc))
    out = Path(args.out)
    path = out.with_suffix(".csv")
    done = set()
    if path.is_file():
        with path.open(newline="") as f:
            done = {(r["controller"], r["level"], int(r["seed"]), int(r["shield"])) for r in csv.DictReader(f)}
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    runs = [(c, True) for c in args.controller] + ([(args.controller[0], False)] if args.unshielded else [])
    tasks = [(c, lv, s, sh) for lv in args.levels for c, sh in runs for s in seeds if (c, lv, s, int(sh)) not in done]
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.is_file()
    rev = git_revision()
    try:
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FIELDS)
            if new:
                w.writeheader()
            for row in run_tasks(_task, tasks, args.workers, initializer=init_worker):
                w.writerow({**row, "git_rev": rev})
                f.flush()
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished episodes are kept in {path}", file=sys.stderr)
        return 130
    with path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["level"] in args.levels and int(r["seed"]) in seeds]
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["level"], r["controller"] + ("@shield" if r["shield"] == "1" else "")), []).append(r)
    lines = ["| level | controller | episodes | success | cancelled | stuck | planned moves masked (mean) | "
             "shield holds (mean) |", "|---|---|---|---|---|---|---|---|"]
    for (lv, c), rs in sorted(groups.items()):
        mean = lambda k: sum(float(r[k]) for r in rs) / len(rs)  # noqa: E731
        lines.append(f"| {lv} | {c} | {len(rs)} | {mean('success_rate'):.3f} | {mean('cancelled_rate'):.3f} | "
                     f"{mean('stuck_rate'):.3f} | {mean('planned_moves_masked'):.1f} | {mean('n_shield_holds'):.1f} |")
    table = "\n".join(lines)
    md = (f"# How often the shield masks the planner's own moves\n\nSeeds {seeds.start}-{seeds.stop - 1}; "
          "`planned moves masked`: decisions where the plan moved a train and the shield masked it. Records: "
          f"`{path}`.\n\n{table}\n\n{provenance(command_line(__file__, argv), [r['git_rev'] for r in rows])}\n")
    write_outputs({path: None, out.with_suffix(".md"): md}, shown=table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
