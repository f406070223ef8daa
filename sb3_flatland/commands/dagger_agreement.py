"""How often a student agrees with the expert along trajectories it drove itself (a DAgger diagnostic).

Example::

    python scripts/dagger_agreement.py --data logs/maze/bc/routing_1/iter_5/data --layer routing

Reads the shards of :mod:`sb3_flatland.training.trajectories`. Only decisions carried out by the student count:
shards collected with expert share ``beta`` = 0, and decisions with more than one allowed action. Routing
decisions are split into branch choices (at a decision point) and holding decisions.
"""

from __future__ import annotations

import sys

from sb3_flatland.cli import ArgumentParser, fail
from sb3_flatland.views import get_view


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="dagger_agreement.py", description="Student/expert agreement on the student's own trajectories.")
    parser.add_argument("--data", nargs="+", required=True, help="shard files or folders")
    parser.add_argument("--layer", default="routing", help="routing (default) or dispatch")
    args = parser.parse_args(argv)



    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.observations.mapf import FEATURE_INDEX
    from sb3_flatland.training.trajectories import load_dataset, read_shard

    try:
        ds = load_dataset(args.data, args.layer)
        betas = {read_shard(f)[1]["beta"] for f in ds.shards}
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    if betas != {0.0}:
        fail(parser.prog, f"the shards were collected with expert shares {sorted(betas)}; only beta = 0 (the student drives) "
             "shows the student's own answers")
    choice = ds.mask.sum(axis=1) > 1
    groups = {"all": choice}
    if get_view(args.layer).takes_mapf_layout:  # the routing layer: branch choices and holding decisions apart
        branch = ds.obs[:, 0, FEATURE_INDEX["at_decision"]] > 0.5
        groups = {"branch choices": choice & branch, "holding decisions": choice & ~branch, "all": choice}
    print(f"| {args.layer} decisions ({len(ds.shards)} episodes) | n | agreement with the expert | expert's answer != Planned/Dispatch |")
    print("|---|---|---|---|")
    for name, sel in groups.items():
        agree = float((ds.action[sel] == ds.expert_action[sel]).mean()) if sel.any() else float("nan")
        print(f"| {name} | {int(sel.sum())} | {agree:.3f} | {float((ds.expert_action[sel] != 0).mean()) if sel.any() else float('nan'):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
