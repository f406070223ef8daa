"""The information probe of the forecast issue: the student with the expert's plan, the forecast or the paper's
observation alone (:mod:`sb3_flatland.analysis.information_probe`).

Example::

    python scripts/information_probe.py --levels 2-4 --train-seeds 60 --test-seeds 20 --rollout-seeds 20 \\
        --workers 2 --work logs/information_probe --out results/information_probe

Stages, each resumed from ``--work``: the shielded expert's episodes on validation seeds (900 on: training, then
held-out, then roll-out seeds, disjoint), one MLP per layer and variant, held-out accuracy, roll-outs of every
variant driving both layers under the shield beside the expert and the heuristics. Writes ``OUT.md`` (the roll-outs:
success, deadlock, cancelled and stuck rates with 95% CIs), ``OUT_heldout.md`` (held-out accuracy, and the share of
the expert's lead over the paper's observation that each variant closes), both with the command and revision,
``OUT.csv`` (the roll-out records), ``OUT_heldout.csv`` and ``OUT.png``. With ``--final-levels`` the students are
also rolled out on the test seeds of those levels (``OUT_test.csv``, ``OUT_test.md``): measured where
every controller of the project is, so ``scripts/compare.py`` pairs them by seed with the committed records of the
others.
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, command_line, fail, level_option, positive_int, with_speed_profile, write_outputs,
)

#: The heuristics the variants are measured against (all shielded); the expert's row joins them.
HEURISTICS = ("conflict_aware", "greedy")


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="information_probe.py", description="Does the student lack information or capacity?")
    parser.add_argument("--levels", nargs="+", default=["2-4"], help="levels (default 2-4, the gate's)")
    parser.add_argument("--speed-profiles", nargs="+", default=["constant"], metavar="PROFILE",
                        help="the levels under each of these speed profiles (constant, fractional; default constant), "
                             "pooled in the fit and rolled out apart (records name a level N-PROFILE)")
    parser.add_argument("--variants", nargs="+", default=None, metavar="VARIANT", help="variants (default: all)")
    parser.add_argument("--train-seeds", type=positive_int, default=60, help="expert episodes per level to fit on (default 60)")
    parser.add_argument("--test-seeds", type=positive_int, default=20, help="held-out expert episodes per level (default 20)")
    parser.add_argument("--rollout-seeds", type=positive_int, default=20, help="roll-out episodes per level and row (default 20)")
    parser.add_argument("--epochs", type=positive_int, default=20, help="training epochs per MLP (default 20)")
    parser.add_argument("--expert", default="pp_decisions",
                        help="the expert: pp_decisions (default) or another planner answering both layers, e.g. "
                             "rescheduler; give each expert its own --work")
    parser.add_argument("--final-levels", nargs="+", default=None, metavar="LEVEL",
                        help="also roll the students out on the test seeds of these levels (OUT_test.csv, OUT_test.md)")
    parser.add_argument("--final-seeds", type=positive_int, default=50,
                        help="test seeds per level of --final-levels (0..N-1, default 50)")
    parser.add_argument("--workers", type=positive_int, default=1, help="processes (default 1)")
    parser.add_argument("--work", default="logs/information_probe", help="working folder: episodes, models (resumed)")
    parser.add_argument("--out", default="results/information_probe", help="output prefix: OUT.md, OUT.csv, OUT.png")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--report-only", action="store_true",
                        help="only rewrite the reports from OUT.csv and OUT_heldout.csv (no --work needed)")
    args = parser.parse_args(argv)

    from sb3_flatland.analysis import information_probe as probe
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.levels import validation_seeds
    from sb3_flatland.reporting import pivot_report, pivot_table, plot_summary, provenance, summarize

    profiles = list(dict.fromkeys(args.speed_profiles))

    def under_profiles(values: list[str]) -> list:
        ids = level_option(parser.prog, values)
        return [lv for p in profiles for lv in with_speed_profile(parser.prog, ids, p)]

    levels = under_profiles(args.levels)
    final_levels = under_profiles(args.final_levels) if args.final_levels else []
    baselines = (args.expert, *HEURISTICS)
    try:
        probe.make_expert(args.expert)
        variants = probe.check_variants(args.variants or list(probe.VARIANTS))
        seeds = validation_seeds(args.train_seeds + args.test_seeds + args.rollout_seeds)
    except Sb3FlatlandError as exc:
        fail(parser.prog, str(exc))
    train = seeds[: args.train_seeds]
    test = seeds[args.train_seeds: args.train_seeds + args.test_seeds]
    rollout = seeds[args.train_seeds + args.test_seeds:]
    work, out = Path(args.work), Path(args.out)
    heldout_csv = out.parent / f"{out.name}_heldout.csv"
    if args.report_only:
        if not (out.with_suffix(".csv").is_file() and heldout_csv.is_file()):
            fail(parser.prog, f"--report-only needs {out.with_suffix('.csv')} and {heldout_csv}")
        from sb3_flatland.evaluation import read_records

        with heldout_csv.open(newline="") as f:
            held = [r for r in csv.DictReader(f) if r["variant"] in variants]
        rows = read_records(out.with_suffix(".csv"))
    else:
        rows, held = _measure(parser.prog, args, probe, variants, levels, train, test, rollout, work, out)
        if rows is None:
            return 130
        shutil.copyfile(work / "heldout.csv", heldout_csv)
        if final_levels and _final(parser.prog, args, probe, variants, final_levels, work, out, argv) is None:
            return 130
    wanted = {f"probe:{v}@shield" for v in variants} | {f"{b}@shield" for b in baselines}
    rows = [r for r in rows if r["controller"] in wanted and int(r["seed"]) in set(rollout)
            and str(r["level"]) in {str(lv) for lv in levels}]
    summary = summarize(rows)
    gaps = ["| variant | " + " | ".join(f"level {lv}" for lv in levels) + " |", "|---|" + "---|" * len(levels)]
    for v in variants:
        cells = [probe.gap_closed(summary, f"probe:{v}@shield", "probe:paper@shield", f"{args.expert}@shield", str(lv))
                 for lv in levels]
        gaps.append(f"| {v} | " + " | ".join("" if c is None else f"{c:.2f}" for c in cells) + " |")
    intro = (f"The shielded expert (`{args.expert}`) drives both layers on validation seeds; one MLP per layer (2 x 256, "
             f"{args.epochs} epochs, levels {', '.join(map(str, levels))} pooled) is fitted per variant on its informative "
             f"decisions ({args.train_seeds} episodes per level, seeds {train[0]}-{train[-1]}), scored on held-out expert "
             f"episodes (seeds {test[0]}-{test[-1]}), then drives both layers under the shield on seeds "
             f"{rollout[0]}-{rollout[-1]} (`sb3_flatland/observations/student_inputs.py` says what each input is).")
    heldout_md = (
        "# The information probe: held-out accuracy and the share of the gap each variant closes\n\n" + intro + "\n\n"
        "## Held-out accuracy on the expert's states\n\n" + probe.heldout_table(held) + "\n\n"
        "Actions: dispatch 0 Dispatch, 1 Wait; routing 0 Planned, 1 Deviate, 2 Stop. Balanced accuracy: the mean "
        "recall over the actions that occur.\n\n"
        "## Share of the expert's lead over the paper's observation that each variant closes\n\n"
        f"(variant - paper) / ({args.expert} - paper), mean roll-out success per level (the roll-outs: "
        f"`{out.with_suffix('.md')}`):\n\n" + "\n".join(gaps) + "\n\n"
        f"Records: `{out.parent / (out.name + '_heldout.csv')}` (held-out), `{out.with_suffix('.csv')}` (roll-outs).\n\n"
        f"{provenance(command_line(__file__, argv), [r.get('git_rev', '') for r in rows])}\n")
    markdown = (
        f"# The information probe: roll-outs of each variant driving both layers under the shield, seeds "
        f"{rollout[0]}-{rollout[-1]}\n\n" + intro
        + " Mean over episodes with 95% bootstrap CI; held-out accuracy and the "
        f"share of the gap closed: `{out.parent / (out.name + '_heldout.md')}`. Records: `{out.with_suffix('.csv')}`.\n\n"
        + pivot_report(summary, ("success_rate", "deadlock_rate", "cancelled_rate", "stuck_rate"), [],
                       command_line(__file__, argv), [r.get("git_rev", "") for r in rows]))
    write_outputs({out.with_suffix(".csv"): None, out.with_suffix(".png"): lambda path: plot_summary(
        summary, path, title="information probe: roll-out success under the shield"),
        out.parent / f"{out.name}_heldout.md": heldout_md, out.with_suffix(".md"): markdown},
        shown=pivot_table(summary, "success_rate"))
    return 0


def _final(prog, args, probe, variants, levels, work: Path, out: Path, argv):
    """Roll the fitted variants out on the test seeds of ``levels`` (resumed from ``OUT_test.csv``) and write
    ``OUT_test.md``; None when interrupted."""
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.evaluation import evaluate
    from sb3_flatland.reporting import pivot_report, pivot_table, summarize

    final_csv = out.parent / f"{out.name}_test.csv"
    seeds = list(range(args.final_seeds))
    specs = [probe.StudentFactory(work, v, args.expert) for v in variants]
    try:
        rows = evaluate(specs, levels, seeds, final_csv, workers=args.workers, progress=not args.no_progress,
                        options=probe.PROBE_OPTIONS)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted; what finished is kept in {final_csv}", file=sys.stderr)
        return None
    summary = summarize(rows)
    markdown = (
        f"# The information probe's students on the test seeds 0-{seeds[-1]}, shielded\n\n"
        f"The variants fitted to the shielded expert (`{args.expert}`) on validation seeds (`{out.with_suffix('.md')}`) "
        "drive both layers under the shield (`scripts/compare.py` pairs them by seed with the other controllers' "
        f"records). Mean over episodes with 95% bootstrap CI. Records: `{final_csv}`.\n\n"
        + pivot_report(summary, ("success_rate", "deadlock_rate", "cancelled_rate", "stuck_rate"), [],
                       command_line(__file__, argv), [r.get("git_rev", "") for r in rows]))
    write_outputs({out.parent / f"{out.name}_test.md": markdown}, shown=pivot_table(summary, "success_rate"))
    return rows


def _measure(prog, args, probe, variants, levels, train, test, rollout, work: Path, out: Path):
    """Collect, fit, score and roll out (each stage resumed from ``work``): ``(roll-out records, held-out rows)``, or
    ``(None, None)`` when interrupted."""
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.evaluation import evaluate

    say = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr))
    try:
        train_paths = probe.collect(work, levels, train, args.workers, progress=not args.no_progress, expert=args.expert)
        test_paths = probe.collect(work, levels, test, args.workers, progress=not args.no_progress, expert=args.expert)
        held = probe.fit_variants(work, variants, train_paths, test_paths, epochs=args.epochs, progress=say)
        specs = [probe.StudentFactory(work, v, args.expert) for v in variants] + [args.expert, *HEURISTICS]
        rows = evaluate(specs, levels, rollout, out.with_suffix(".csv"), workers=args.workers,
                        progress=not args.no_progress, options=probe.PROBE_OPTIONS)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted; what finished is kept in {work} and {out.with_suffix('.csv')}", file=sys.stderr)
        return None, None
    return rows, held


if __name__ == "__main__":
    sys.exit(main())
