"""Validation curves of training runs in one figure.

Example::

    python scripts/plot_training.py --run "routing=results/routing_level1" --run "monolithic=results/monolithic_level1" \\
        --out results/training_curves.png

Each ``--run LABEL=RUN_DIR`` names a folder with the ``evaluations.npz`` written during training
(validation seeds 900+, deterministic policy): one line per run, mean return (``--metric success``: success
rate) with a ±1 std band. Also writes ``OUT.md``: per run the best and the last evaluation and how far the last
is below the best, with the command and git revision.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sb3_flatland.cli import ArgumentParser, command_line, fail, key_value_pairs, write_outputs


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="plot_training.py", description="Validation curves of training runs.")
    parser.add_argument("--run", action="append", required=True, metavar="LABEL=RUN_DIR", help="a run folder and its label (repeatable)")
    parser.add_argument("--out", default="results/training_curves.png", help="PNG to write")
    parser.add_argument("--metric", default="return", help="return (default) or success: what the curves show")
    parser.add_argument("--title", help="figure title (default: validation METRIC during training)")
    args = parser.parse_args(argv)

    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.reporting import provenance
    from sb3_flatland.training.curves import CURVE_METRICS, curves_table, plot_curves

    runs = key_value_pairs(parser.prog, "--run", args.run, "LABEL=RUN_DIR")
    if not args.out.endswith(".png"):
        fail(parser.prog, f"--out {args.out!r} must end in .png")
    if args.metric not in CURVE_METRICS:
        fail(parser.prog, f"unknown --metric {args.metric!r}; known: {', '.join(CURVE_METRICS)}")
    label = CURVE_METRICS[args.metric][1]
    title = args.title or f"{label} during training"
    try:
        table = curves_table(runs, args.metric)
        out = plot_curves(runs, args.out, title=title, metric=args.metric)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    write_outputs({out: None, Path(args.out).with_suffix(".md"):
                   f"# {title}\n\n{label[0].upper() + label[1:]} (mean ± std over the validation seeds) of each run.\n\n"
                   f"{table}\n\n{provenance(command_line(__file__, argv))}\n"}, shown=table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
