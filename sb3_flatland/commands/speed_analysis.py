"""Speed impact: active-train concurrency of constant vs fractional speed profiles (paper, "Speed Impact").

Example::

    python scripts/speed_analysis.py --level 4 --seeds 10 --out results/speed_impact

Writes ``OUT.png`` (mean active trains vs timestep per profile, 95% percentile-bootstrap CI over
seeds per timestep), ``OUT.md`` (operational window and peak concurrency per profile with CIs, and
provenance) and ``OUT.csv`` (the curves). ``--mode timetable`` (default) counts trains inside their
timetable window (earliest_departure <= t <= latest_arrival); ``--mode simulated`` plays the episode
with ``--controller`` and counts trains on the map.
"""

from __future__ import annotations

from pathlib import Path

from sb3_flatland.cli import ArgumentParser, command_line, fail, non_negative_int, one_level, positive_int, write_outputs
from sb3_flatland.registry import make_controller


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="speed_analysis.py", description="Active-train concurrency: constant vs fractional speed.")
    parser.add_argument("--level", default="4", help="level id 0-4 (default 4)")
    parser.add_argument("--seeds", type=positive_int, default=10, help="number of seeds (default 10)")
    parser.add_argument("--seed-start", type=non_negative_int, default=0, help="first seed (default 0)")
    parser.add_argument("--mode", choices=("timetable", "simulated"), default="timetable",
                        help="timetable: trains within [earliest_departure, latest_arrival]; simulated: trains on the map")
    parser.add_argument("--controller", default="pp", help="controller for --mode simulated (default pp)")
    parser.add_argument("--out", default="results/speed_impact", help="output prefix: writes OUT.png, OUT.md, OUT.csv")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    from sb3_flatland.analysis import speed
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.reporting import provenance

    level = one_level(parser.prog, args.level)
    if args.mode == "simulated":

        try:
            make_controller(args.controller)
        except Sb3FlatlandError as exc:
            fail(parser.prog, str(exc))
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    try:
        result = speed.speed_impact(level, seeds, mode=args.mode, controller=args.controller, progress=not args.no_progress)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    out = Path(args.out)
    command = command_line(__file__, argv)
    md = speed.markdown_report(result, provenance(command))
    write_outputs({out.with_suffix(".md"): md, out.with_suffix(".png"): lambda path: speed.plot(result, path),
                   out.with_suffix(".csv"): lambda path: speed.write_curves_csv(result, path)}, shown=md.rstrip("\n"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
