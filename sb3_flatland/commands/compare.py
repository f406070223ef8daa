"""One comparison of every method: per-episode records of several evaluations side by side.

Example::

    python scripts/compare.py --records results/baselines.csv results/pp.csv results/learned_baselines.csv \\
        --label "greedy+results/routing_level1/best_model.zip=greedy + routing agent" --out results/comparison

Reads the CSVs written by ``scripts/evaluate.py`` (nothing is re-run) and writes ``OUT.md`` (one
table per metric: controllers x levels, mean and 95% bootstrap CI, then the git revisions of every
row), ``OUT.png`` (the headline figure: success against level, one line per controller with its 95% CI
band, families of methods told apart by colour and line style) and ``OUT_metrics.png`` (the paper's results
figure: four metrics per level, grouped bars). ``--controllers`` picks and orders the controllers (default:
all, in the order they appear); ``--label SPEC=NAME`` renames one; ``--family SPEC=FAMILY`` sets the family of
one (heuristic, planner, imitation or RL; by default read from the spec, see
:func:`sb3_flatland.reporting.method_family`). ``--paired A B`` (repeatable) adds, for the first metric, a table of
A minus B paired by seed: mean difference, its standard error and the number of seeds per level
(:func:`sb3_flatland.reporting.paired_differences`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import ArgumentParser, command_line, fail, key_value_pairs, write_outputs


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="compare.py", description="Side-by-side table and figure of several evaluations.")
    parser.add_argument("--records", nargs="+", required=True, help="per-episode CSVs written by scripts/evaluate.py")
    parser.add_argument("--controllers", nargs="+", help="controller specs to show, in this order (default: all)")
    parser.add_argument("--label", action="append", default=[], metavar="SPEC=NAME", help="display name of a controller (repeatable)")
    parser.add_argument("--metrics", nargs="+", metavar="NAME",
                        help="metrics to tabulate, in this order (default: the summary metrics; more: n_decisions, n_arrived, wall_time_s)")
    parser.add_argument("--family", action="append", default=[], metavar="SPEC=FAMILY",
                        help="family of a controller in the headline figure: heuristic, planner, imitation or RL "
                        "(repeatable; default: read from the spec)")
    parser.add_argument("--paired", nargs=2, action="append", default=[], metavar=("A", "B"),
                        help="also a table of A minus B paired by seed (mean ± standard error per level; repeatable)")
    parser.add_argument("--out", default="results/comparison", help="output prefix: writes OUT.md, OUT.png and OUT_metrics.png")
    args = parser.parse_args(argv)

    from sb3_flatland.evaluation import read_records
    from sb3_flatland.reporting import (
        EXTRA_METRICS, FAMILIES, SUMMARY_METRICS, episode_span, labelled_summary, method_family, metric_label,
        paired_table, pivot_report, pivot_table, plot_headline, plot_summary,
    )

    metrics = args.metrics or list(SUMMARY_METRICS)
    bad = [m for m in metrics if m not in SUMMARY_METRICS and m not in EXTRA_METRICS]
    if bad:
        fail(parser.prog, f"unknown metric {bad[0]!r}; known: {', '.join([*SUMMARY_METRICS, *EXTRA_METRICS])}")

    labels = key_value_pairs(parser.prog, "--label", args.label, "SPEC=NAME")
    family_of = key_value_pairs(parser.prog, "--family", args.family, "SPEC=FAMILY")
    bad = {spec: f for spec, f in family_of.items() if f not in FAMILIES}
    if bad:
        spec, f = next(iter(bad.items()))
        fail(parser.prog, f"--family {spec}={f}: unknown family {f!r}; known: {', '.join(FAMILIES)}")
    rows, source = [], {}
    for path in args.records:
        if not Path(path).is_file():
            fail(parser.prog, f"records file {path!r} does not exist")
        for r in read_records(Path(path)):
            key = (r["controller"], str(r["level"]), r["seed"])
            if key in source and source[key] != path:
                fail(parser.prog, f"controller {key[0]!r}, level {key[1]}, seed {key[2]} is in both {source[key]} and {path}")
            source[key] = path
            rows.append(r)
    found = list(dict.fromkeys(r["controller"] for r in rows))
    wanted = args.controllers or found
    missing = [c for c in wanted if c not in found]
    if missing:
        fail(parser.prog, f"no records for {', '.join(map(repr, missing))}; found: {', '.join(found)}")
    unshown = [c for pair in args.paired for c in pair if c not in wanted]
    if unshown:
        fail(parser.prog, f"--paired names controllers that are not shown: {', '.join(dict.fromkeys(unshown))}")
    for flag, named in (("--label", labels), ("--family", family_of)):
        unknown = sorted(set(named) - set(wanted))
        if unknown:
            fail(parser.prog, f"{flag} names controllers that are not shown: {', '.join(unknown)}")
    order = {c: i for i, c in enumerate(wanted)}
    rows = sorted((r for r in rows if r["controller"] in order), key=lambda r: order[r["controller"]])
    summary = labelled_summary(rows, metrics, labels)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    command = command_line(__file__, argv)
    header = [f"# Comparison of {len(wanted)} controllers\n",
              "Mean over episodes with 95% bootstrap confidence interval; "
              f"{episode_span(summary)} episodes per cell. Records: "
              + ", ".join(f"`{p}`" for p in args.records) + ".\n"]
    if labels:
        header.append("Names: " + "; ".join(f"{name} = `{spec}`" for spec, name in labels.items()) + ".\n")
    families = {labels.get(spec, spec): family_of.get(spec) or method_family(spec) for spec in wanted}
    report = pivot_report(summary, metrics, header, command, [r.get("git_rev", "") for r in rows])
    if args.paired:
        section = (f"## Paired differences: {metric_label(metrics[0])}\n\nA minus B over the seeds both played, per "
                   "level: mean ± standard error (seeds).\n\n" + paired_table(rows, [tuple(p) for p in args.paired],
                                                                         metrics[0], labels) + "\n\n")
        cut = report.rindex("- command:")
        report = report[:cut] + section + report[cut:]
    write_outputs({
        out.with_suffix(".md"): report,
        out.with_suffix(".png"): lambda path: plot_headline(summary, path, families, title="trains delivered (success rate) per level"),
        out.with_name(out.name + "_metrics.png"): lambda path: plot_summary(summary, path, title="all controllers"),
    }, shown=pivot_table(summary, "success_rate"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
