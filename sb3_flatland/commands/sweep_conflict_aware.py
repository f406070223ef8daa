"""Pick the ConflictAwareDispatcher's margin / any-vs-all rule on development seeds (not the evaluation seeds).

Prints the mean success rate (with GreedyRouter) per level for each setting. Usage::

    python scripts/sweep_conflict_aware.py --levels 1-4 --seeds 100-107
"""

from __future__ import annotations

import itertools
import sys
import warnings

import numpy as np

from sb3_flatland.cli import ArgumentParser, add_speed_profile_option, fail, parse_levels, with_speed_profile


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="sweep_conflict_aware.py", description=__doc__.split("\n")[0])
    parser.add_argument("--levels", nargs="+", default=["1-4"])
    parser.add_argument("--seeds", default="100-107", help="seed range a-b (inclusive)")
    add_speed_profile_option(parser)
    parser.add_argument("--margins", type=int, nargs="+", default=[0, 2, 5])
    args = parser.parse_args(argv)
    try:
        levels = parse_levels(args.levels)
        seeds = parse_levels([args.seeds])
    except ValueError as exc:
        fail(parser.prog, str(exc))
    levels = with_speed_profile(parser.prog, levels, args.speed_profile)
    from sb3_flatland.controllers import ConflictAwareDispatcher, GreedyRouter, HierarchicalController
    from sb3_flatland.evaluation import make_simulator, run_episode

    warnings.simplefilter("ignore")
    for margin, require_all in itertools.product(args.margins, [False, True]):
        res = {}
        for lvl in levels:
            success = []
            for seed in seeds:
                c = HierarchicalController(ConflictAwareDispatcher(margin=margin, require_all=require_all), GreedyRouter())
                success.append(run_episode(c, make_simulator(c, lvl, seed)).success_rate)
            res[lvl] = round(float(np.mean(success)), 3)
        print(f"margin={margin} require_all={require_all}: success per level {res}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
