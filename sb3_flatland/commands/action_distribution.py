"""Action distribution of a monolithic policy: OFF-MAP, ON-MAP BRANCH and ON-MAP HOLDING decisions, their Flatland actions.

Example::

    python scripts/action_distribution.py --model logs/maskable_ppo/monolithic_1/best_model.zip --level 2 --episodes 20 --out results/action_distribution
    python scripts/action_distribution.py --controller random --level 0 --episodes 20
    python scripts/action_distribution.py --controller random --level 0 --episodes 20 --decision-set decision_points

Runs the MonolithicView on level seeds ``SEED_START..SEED_START+EPISODES-1`` with the trained model
(deterministic, with the view's action masks) or, with ``--controller random``, a seeded uniformly
random allowed action, under the view's ``--decision-set`` (default ``signals``; the paper's is
``decision_points``). Each decision is OFF-MAP (a dispatch), ON-MAP BRANCH (at a decision point, a state
with more than one exit) or ON-MAP HOLDING (elsewhere on the map: a holding decision of the set, empty
under ``decision_points``). Writes ``OUT.png`` and ``OUT.md`` (shares, histograms, the fraction of
off-map actions that are departures, provenance).
"""

from __future__ import annotations

from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_sim_options, add_speed_profile_option, command_line, fail, non_negative_int, one_level, positive_int, sim_options, with_speed_profile, write_outputs,
)

#: Policies usable without a model on the MonolithicView (no named controller decides in Flatland actions there).
POLICIES = ("random",)


def main(argv: list[str] | None = None) -> int:

    parser = ArgumentParser(prog="action_distribution.py", description="Flatland action distribution of a monolithic policy.")
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", metavar="PATH.zip", help="trained MonolithicView model (MaskablePPO)")
    who.add_argument("--controller", metavar="NAME", help=f"policy without a model: {', '.join(POLICIES)} (seeded, masked)")
    parser.add_argument("--level", default="0", help="level id 0-4 (default 0)")
    add_speed_profile_option(parser)
    parser.add_argument("--episodes", type=positive_int, default=20, help="episodes (default 20)")
    parser.add_argument("--seed-start", type=non_negative_int, default=0, help="first level seed (default 0)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="RNG seed of the random policy (default 0)")
    add_sim_options(parser, shield=False)
    parser.add_argument("--out", default="results/action_distribution", help="output prefix: writes OUT.png, OUT.md")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    from sb3_flatland.errors import Sb3FlatlandError

    level = one_level(parser.prog, with_speed_profile(parser.prog, [args.level], args.speed_profile)[0])
    options = sim_options(parser.prog, args)
    model, label = None, None
    if args.model is not None:
        if not Path(args.model).is_file():
            fail(parser.prog, f"model file {args.model!r} does not exist")
        from sb3_flatland.controllers.policy import PolicyController

        try:
            model = PolicyController.load(args.model, view="monolithic").model
        except Sb3FlatlandError as exc:
            fail(parser.prog, str(exc))
        label = Path(args.model).stem
    elif args.controller not in POLICIES:
        fail(parser.prog, f"controller {args.controller!r} cannot decide on the MonolithicView; use one of: "
             f"{', '.join(POLICIES)}, or --model PATH.zip")
    else:
        label = args.controller

    from sb3_flatland.analysis import actions
    from sb3_flatland.reporting import provenance

    try:
        dist = actions.collect_action_distribution(
            level, args.episodes, model=model, seed=args.seed, seed_start=args.seed_start,
            progress=not args.no_progress, label=label, decision_set=options.decision_set,
        )
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    out = Path(args.out)
    command = command_line(__file__, argv)
    md = actions.markdown_report(dist, provenance(command))
    write_outputs({out.with_suffix(".md"): md, out.with_suffix(".png"): lambda path: actions.plot(dist, path)}, shown=md.rstrip("\n"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
