"""The section model of one map: its cells coloured by section kind, the holds of a decision set, a table per kind.

Example::

    python scripts/plot_sections.py --level 2 --seed 0 --out results/sections

Sections (:mod:`sb3_flatland.sim.sections`): junction cells; single lines (track between junctions that is the only
one between its ends, or ends in a dead end: opposing trains cannot pass on it); parallel lines (one of several
lines between the same two junction clusters: double track, passing loops, parallel platforms). Writes ``OUT.png``
and ``OUT.md`` (sections, cells and holding states per kind for every decision set, with the command and revision).
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_sim_options, add_speed_profile_option, command_line, non_negative_int, one_level, sim_options, with_speed_profile, write_outputs,
)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="plot_sections.py", description="The section model of one map.")
    parser.add_argument("--level", default="2", help="level id 0-4 (default 2)")
    add_speed_profile_option(parser)
    parser.add_argument("--seed", type=non_negative_int, default=0, help="level seed (default 0)")
    add_sim_options(parser, note="; the figure marks its holds", shield=False)
    parser.add_argument("--out", default="results/sections", help="output prefix: writes OUT.png, OUT.md")
    args = parser.parse_args(argv)

    from sb3_flatland.levels import make_env

    level = one_level(parser.prog, with_speed_profile(parser.prog, [args.level], args.speed_profile)[0])
    options = sim_options(parser.prog, args)

    from sb3_flatland.analysis.sections import plot_sections, sections_table
    from sb3_flatland.reporting import git_revision, provenance
    from sb3_flatland.sim.rail_graph import RailGraph
    from sb3_flatland.sim.sections import sections

    env = make_env(level, args.seed)  # built and reset
    graph = RailGraph(env.rail)
    model = sections(graph)
    out = Path(args.out)
    name = f"level {args.level}, seed {args.seed} ({graph.height} x {graph.width})"
    table = sections_table(graph, model)
    markdown = (f"# Sections of {name}\n\n![sections]({out.with_suffix('.png').name})\n\n{table}\n\n"
                f"{provenance(command_line(__file__, argv), [git_revision()])}\n")
    write_outputs({out.with_suffix(".png"): lambda path: plot_sections(graph, model, path, options.decision_set, title=f"sections of {name}"),
                   out.with_suffix(".md"): markdown}, shown=table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
