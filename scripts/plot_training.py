#!/usr/bin/env python
"""Validation curves of training runs in one figure.

Example::

    python scripts/plot_training.py --run "routing=results/routing_level1" --run "monolithic=results/monolithic_level1" \\
        --out results/training_curves.png

Each ``--run LABEL=RUN_DIR`` names a folder with the ``evaluations.npz`` written during training
(validation seeds 900-909, deterministic policy): one line per run, mean return with a ±1 std band.
Also writes ``OUT.md``: per run the best and the last evaluation, with the command and git revision.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sb3_flatland.cli import ArgumentParser, command_line, fail, key_value_pairs  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="plot_training.py", description="Validation curves of training runs.")
    parser.add_argument("--run", action="append", required=True, metavar="LABEL=RUN_DIR", help="a run folder and its label (repeatable)")
    parser.add_argument("--out", default="results/training_curves.png", help="PNG to write")
    parser.add_argument("--title", default="validation return during training", help="figure title")
    args = parser.parse_args(argv)

    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.reporting import provenance
    from sb3_flatland.training.curves import curves_table, plot_curves

    runs = key_value_pairs(parser.prog, "--run", args.run, "LABEL=RUN_DIR")
    if not args.out.endswith(".png"):
        fail(parser.prog, f"--out {args.out!r} must end in .png")
    try:
        table = curves_table(runs)
        out = plot_curves(runs, args.out, title=args.title)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    md = Path(args.out).with_suffix(".md")
    md.write_text(f"# {args.title}\n\nValidation return (mean ± std over the validation seeds) of each run.\n\n"
                  f"{table}\n\n{provenance(command_line(__file__, argv))}\n")
    print(table)
    print(f"wrote {out} and {md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
