"""Summaries of per-episode records: mean and 95% confidence interval per metric, markdown and PNG.

The confidence interval is the percentile bootstrap of the mean (2,000 resamples, fixed seed), the
interval the paper's figures show ("95% Confidence Interval"); it needs no normality assumption and
stays inside [0, 1] for rates. The resamples index the values in order, so :func:`summarize` puts
each group's episodes in seed order first: a records file gives the same intervals whatever the
order of its rows (parallel evaluation appends them as episodes finish).
"""

from __future__ import annotations

import math
import platform
import subprocess
import sys
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sb3_flatland.specs import SHIPPED_JUDGE, Search, leaves, parse_spec

#: Metrics shown in summaries, with their labels; the first four are the paper's.
SUMMARY_METRICS = {
    "success_rate": "success",
    "deadlock_rate": "deadlock",
    "cancelled_rate": "cancelled",
    "arrival_delay": "delay [steps]",
    "stuck_rate": "stuck",
    "normalized_reward": "norm. reward",
}
#: Further per-episode columns that summaries can show on request (``scripts/compare.py --metrics``).
EXTRA_METRICS = {
    "n_decisions": "decisions per episode",
    "n_arrived": "trains arrived",
    "n_shield_holds": "shield holds per episode",
    # The machine's and its load's as much as the controller's: compare rows run side by side.
    "wall_time_s": "wall time per episode [s]",
}


def metric_label(metric: str) -> str:
    """Column title of a metric."""
    return SUMMARY_METRICS.get(metric) or EXTRA_METRICS.get(metric, metric)


def _digits(metric: str) -> int:
    return {"arrival_delay": 1, "n_decisions": 0, "n_arrived": 1, "n_shield_holds": 0, "wall_time_s": 1}.get(metric, 2)


def bootstrap_ci(values: Sequence[float], n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high) of the finite ``values``; NaNs are dropped, all-NaN gives NaNs.

    The result depends on the order of ``values`` (the resampled indices are fixed by ``seed``).
    """
    x = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    alpha = (1 - level) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha])
    return mean, float(lo), float(hi)


def summarize(rows: Sequence[dict], metrics: Sequence[str] = tuple(SUMMARY_METRICS)) -> list[dict]:
    """One summary row per (level, controller): ``n`` episodes and ``{metric}_mean/_lo/_hi``.

    Rows are ordered by level, then by the controllers' first appearance in ``rows``. Each group's
    episodes are sorted by seed (then by their metric values, for rows without a seed or with the
    same seed) before resampling, so the means and intervals do not depend on the order of ``rows``.
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((str(r["level"]), str(r["controller"])), []).append(r)
    out = []
    order = {c: i for i, c in enumerate(dict.fromkeys(str(r["controller"]) for r in rows))}
    for (level, ctrl), rs in sorted(groups.items(), key=lambda kv: (_level_key(kv[0][0]), order[kv[0][1]])):
        rs = sorted(rs, key=lambda r: tuple(_order_key(r.get(k)) for k in ("seed", *metrics)))
        row = {"level": level, "controller": ctrl, "n": len(rs)}
        for m in metrics:
            # a column an older records file lacks (e.g. n_shield_holds) is NaN there, left out of the mean
            mean, lo, hi = bootstrap_ci([float(r.get(m, math.nan)) for r in rs])
            row[f"{m}_mean"], row[f"{m}_lo"], row[f"{m}_hi"] = mean, lo, hi
        out.append(row)
    return out


def _order_key(value) -> tuple:
    """Total order of record cells: numbers (numeric strings included) by value, then NaN, then the rest as text."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return (2, 0.0, str(value))
    return (1, 0.0, "") if math.isnan(x) else (0, x, "")


def _level_key(level: str):
    return (0, int(level)) if level.isdigit() else (1, level)


def _fmt(mean: float, lo: float, hi: float, digits: int) -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def markdown_table(summary: Sequence[dict], metrics: Sequence[str] = tuple(SUMMARY_METRICS)) -> str:
    """Markdown table: one row per (level, controller), cells ``mean [95% CI]``."""
    header = "| level | controller | episodes | " + " | ".join(metric_label(m) for m in metrics) + " |"
    sep = "|---|---|---|" + "---|" * len(metrics)
    lines = [header, sep]
    for row in summary:
        cells = [_fmt(row[f"{m}_mean"], row[f"{m}_lo"], row[f"{m}_hi"], _digits(m)) for m in metrics]
        lines.append(f"| {row['level']} | {row['controller']} | {row['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pivot_table(summary: Sequence[dict], metric: str = "success_rate") -> str:
    """Markdown table of one metric: one row per controller, one column per level, cells ``mean [95% CI]``.

    Controllers keep their order of first appearance in ``summary``; a (controller, level) pair with
    no episodes is ``–``.
    """
    controllers = list(dict.fromkeys(r["controller"] for r in summary))
    levels = sorted(dict.fromkeys(r["level"] for r in summary), key=_level_key)
    cell = {(r["controller"], r["level"]): r for r in summary}
    digits = _digits(metric)
    lines = ["| controller | " + " | ".join(f"level {lv}" for lv in levels) + " |", "|---|" + "---|" * len(levels)]
    for c in controllers:
        cells = [
            _fmt(r[f"{metric}_mean"], r[f"{metric}_lo"], r[f"{metric}_hi"], digits) if (r := cell.get((c, lv))) else "–"
            for lv in levels
        ]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def labelled_summary(rows: Sequence[dict], metrics: Sequence[str] = tuple(SUMMARY_METRICS),
                     labels: Mapping[str, str] | None = None) -> list[dict]:
    """:func:`summarize` of ``rows`` over ``metrics`` and the summary metrics (the ones :func:`plot_summary`
    draws), with each controller renamed by ``labels`` (spec -> display name; unnamed ones keep their spec)."""
    summary = summarize(rows, list(dict.fromkeys([*SUMMARY_METRICS, *metrics])))
    for s in summary:
        s["controller"] = (labels or {}).get(s["controller"], s["controller"])
    return summary


def episode_span(summary: Sequence[dict]) -> str:
    """Episodes per (controller, level) cell of a summary: ``50``, or ``48-50`` when the cells differ."""
    counts = [s["n"] for s in summary] or [0]
    lo, hi = min(counts), max(counts)
    return str(lo) if lo == hi else f"{lo}-{hi}"


def paired_differences(rows: Sequence[dict], minuend: str, subtrahend: str, metric: str = "success_rate") -> list[dict]:
    """Per level, ``minuend - subtrahend`` of ``metric`` over the seeds both controllers played there.

    :param rows: per-episode records (``controller``, ``level``, ``seed`` and the metric).
    :return: one dict per level with a pair, in level order: ``level``, ``n`` (seeds paired), ``mean`` (mean
        difference), ``se`` (its standard error, ``std(ddof=1) / sqrt(n)``; NaN for one pair).
    """
    values: dict[tuple[str, str], dict[int, float]] = {}
    for r in rows:
        if r["controller"] in (minuend, subtrahend):
            values.setdefault((r["controller"], str(r["level"])), {})[int(r["seed"])] = float(r[metric])
    out = []
    levels = sorted({lv for _, lv in values}, key=_level_key)
    for lv in levels:
        a, b = values.get((minuend, lv), {}), values.get((subtrahend, lv), {})
        seeds = sorted(set(a) & set(b))
        if not seeds:
            continue
        d = np.array([a[s] - b[s] for s in seeds])
        se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
        out.append({"level": lv, "n": len(d), "mean": float(d.mean()), "se": se})
    return out


def paired_table(rows: Sequence[dict], pairs: Sequence[tuple[str, str]], metric: str = "success_rate",
                 labels: Mapping[str, str] | None = None) -> str:
    """Markdown: one row per ``(minuend, subtrahend)`` pair, one column per level, cells ``mean ± se (n)`` of the
    paired differences (:func:`paired_differences`); a level without a pair is ``–``."""
    labels = labels or {}
    diffs = {pair: {d["level"]: d for d in paired_differences(rows, *pair, metric)} for pair in pairs}
    levels = sorted({lv for per in diffs.values() for lv in per}, key=_level_key)
    digits = _digits(metric) + 1
    lines = ["| difference | " + " | ".join(f"level {lv}" for lv in levels) + " |", "|---|" + "---|" * len(levels)]
    for (a, b), per in diffs.items():
        cells = []
        for lv in levels:
            d = per.get(lv)
            if d is None:
                cells.append("–")
                continue
            # A mean below 1e-12 is the float noise of rates that cancel (6/7 - 1 + 4/7 - 3/7), not a difference.
            mean = 0.0 if abs(d["mean"]) < 1e-12 else d["mean"]
            cells.append(f"{mean:+.{digits}f} ± {d['se']:.{digits}f} ({d['n']})")
        lines.append(f"| {labels.get(a, a)} − {labels.get(b, b)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pivot_report(summary: Sequence[dict], metrics: Sequence[str], header: Sequence[str], command: Sequence[str] | str,
                 revisions: Sequence[str] = ()) -> str:
    """Markdown of several controllers side by side: the ``header`` paragraphs, one controllers x levels table
    (:func:`pivot_table`) per metric, then the :func:`provenance` of ``command`` and the rows' ``revisions``."""
    sections = list(header)
    for metric in metrics:
        sections.append(f"## {metric_label(metric)}\n\n{pivot_table(summary, metric)}\n")
    sections.append(provenance(command, revisions) + "\n")
    return "\n".join(sections)


def provenance(command: Sequence[str] | str, revisions: Sequence[str] = ()) -> str:
    """Markdown lines naming the command, git revision(s) and machine that produced a result.

    :param revisions: the revisions recorded with the summarised rows (default: the current one).
    """
    cmd = command if isinstance(command, str) else " ".join(command)
    revs = sorted({r for r in revisions if r}) or [git_revision()]
    return "\n".join(
        [
            f"- command: `{cmd}`",
            f"- git revision{'s' if len(revs) > 1 else ''} of the code that produced the rows: {', '.join(f'`{r}`' for r in revs)}",
            f"- machine: {platform.platform()}, Python {sys.version.split()[0]}, {_cpu_count()} CPUs",
        ]
    )


#: Paths whose changes alter results (tests and docs do not).
CODE_PATHS = ("sb3_flatland", "scripts", "zoo_configs", "setup.cfg", "pyproject.toml")


def git_revision() -> str:
    """Short hash of HEAD, with ``-dirty`` when the code (:data:`CODE_PATHS`) differs from it; ``unknown`` outside git."""
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=normal", "--", *CODE_PATHS],
            cwd=root, capture_output=True, text=True, check=True,
        ).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _cpu_count() -> int:
    import os

    return os.cpu_count() or 1


def write_report(rows: Sequence[dict], prefix: Path | str, heading: str, intro: str, command: str, figure_title: str) -> str:
    """Summarise ``rows`` into ``PREFIX.md`` (heading, intro, table, provenance) and ``PREFIX.png``.

    :return: the markdown table.
    """
    prefix = Path(prefix)
    summary, table, markdown = summary_report(rows, heading, intro, command)
    prefix.with_suffix(".md").write_text(markdown)
    plot_summary(summary, prefix.with_suffix(".png"), title=figure_title)
    return table


def summary_report(rows: Sequence[dict], heading: str, intro: str, command: str) -> tuple[list[dict], str, str]:
    """``(summary, table, markdown)`` of ``rows``: :func:`summarize`, its :func:`markdown_table`, and the markdown of
    :func:`write_report` (heading, intro, table, provenance)."""
    summary = summarize(rows)
    table = markdown_table(summary)
    return summary, table, f"# {heading}\n\n{intro}\n\n{table}\n\n{provenance(command, [r.get('git_rev', '') for r in rows])}\n"


def save_figure(fig, path: Path | str) -> Path:
    """Lay out ``fig``, write it as a PNG to ``path`` (parents created) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: Marker of the n-th controller in a line figure (colour alone is hard to tell apart in print).
_MARKERS = "osD^vPX*"


def plot_summary(summary: Sequence[dict], path: Path | str, title: str = "", lines: bool = False) -> Path:
    """The paper's results figure: the four metrics per level, 95% CI error bars, one colour per controller.

    :param lines: one line with markers per controller across the levels (the paper's ablation figure)
        instead of grouped bars.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = list(SUMMARY_METRICS)[:4]
    controllers = list(dict.fromkeys(r["controller"] for r in summary))
    levels = sorted(dict.fromkeys(r["level"] for r in summary), key=_level_key)
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    # Lines need only enough offset to keep the error bars of one level apart.
    width = (0.3 if lines else 0.8) / max(len(controllers), 1)
    colours = plt.get_cmap("tab10")
    for ax, m in zip(axes, metrics):
        for ci, ctrl in enumerate(controllers):
            xs, ys, lo, hi = [], [], [], []
            for li, lv in enumerate(levels):
                row = next((r for r in summary if r["level"] == lv and r["controller"] == ctrl), None)
                if row is None or math.isnan(row[f"{m}_mean"]):
                    continue
                xs.append(li + (ci - (len(controllers) - 1) / 2) * width)
                ys.append(row[f"{m}_mean"])
                lo.append(row[f"{m}_mean"] - row[f"{m}_lo"])
                hi.append(row[f"{m}_hi"] - row[f"{m}_mean"])
            if lines:
                ax.errorbar(xs, ys, yerr=[lo, hi], capsize=2, color=colours(ci), marker=_MARKERS[ci % len(_MARKERS)],
                            markersize=4, linewidth=1.2, label=ctrl)
            else:
                ax.bar(xs, ys, width=width, yerr=[lo, hi], capsize=2, color=colours(ci), label=ctrl)
        ax.set_xticks(range(len(levels)), [f"Test {lv}" for lv in levels])
        ax.set_title(SUMMARY_METRICS[m])
        if m != "arrival_delay":
            ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    # Beside the last panel, so that it covers no bars however many controllers there are.
    axes[-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


#: Method families of the headline figure, in legend order: colour map and line style of each.
FAMILIES = {
    "heuristic": ("Oranges", "--"),
    "planner": ("Blues", "-"),
    "imitation": ("Greens", "-"),
    "RL": ("Purples", ":"),
}


def method_family(spec: str) -> str:
    """The family of a controller spec in the headline figure: ``planner`` (``pp*``), ``imitation`` (``maze``,
    ``mcts(...)`` and cloned models under ``results/maze*``, ``results/paper_recipe`` or shipped as
    ``sb3_flatland/models/maze_*``), ``RL`` (any other trained model, a judge included, and ``judge``, the shipped
    one) or ``heuristic``."""
    tree = parse_spec(spec)
    parts = leaves(tree)
    models = any(p.is_model_file or p.is_judge_file or p.text == SHIPPED_JUDGE for p in parts)
    if any(p.text.startswith("pp") for p in parts) and not models:
        return "planner"
    if isinstance(tree, Search) or "maze" in spec or "paper_recipe" in spec:
        return "imitation"
    return "RL" if models else "heuristic"


def plot_headline(summary: Sequence[dict], path: Path | str, families: Mapping[str, str], metric: str = "success_rate",
                  title: str = "") -> Path:
    """Success (or ``metric``) against level, one line per controller with its 95% CI as a band.

    Families (``families``: controller -> a key of :data:`FAMILIES`) are told apart by colour map and line
    style, the methods of one family by shade and marker, so every line has a look of its own however many
    there are.

    :raises ValueError: for a controller without a family, or an unknown family.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    controllers = list(dict.fromkeys(r["controller"] for r in summary))
    missing = [c for c in controllers if families.get(c) not in FAMILIES]
    if missing:
        raise ValueError(f"no known family for {missing[0]!r} (families: {', '.join(FAMILIES)})")
    levels = sorted(dict.fromkeys(r["level"] for r in summary), key=_level_key)
    members = {f: [c for c in controllers if families[c] == f] for f in FAMILIES}
    fig, ax = plt.subplots(figsize=(9, 5.2))
    for family, (cmap_name, style) in FAMILIES.items():
        group = members[family]
        cmap = plt.get_cmap(cmap_name)
        for k, ctrl in enumerate(group):
            # Shades from mid to dark: the lightest ones vanish on white.
            colour = cmap(0.45 + 0.5 * (k + 1) / (len(group) + 1) if len(group) > 1 else 0.75)
            rows = [next((r for r in summary if r["level"] == lv and r["controller"] == ctrl), None) for lv in levels]
            pts = [(i, r) for i, r in enumerate(rows) if r is not None and not math.isnan(r[f"{metric}_mean"])]
            xs = [i for i, _ in pts]
            ax.plot(xs, [r[f"{metric}_mean"] for _, r in pts], linestyle=style, color=colour, linewidth=1.8,
                    marker=_MARKERS[k % len(_MARKERS)], markersize=6, label=ctrl if family in ctrl else f"{ctrl} ({family})")
            ax.fill_between(xs, [r[f"{metric}_lo"] for _, r in pts], [r[f"{metric}_hi"] for _, r in pts],
                            color=colour, alpha=0.12, linewidth=0)
    ax.set_xticks(range(len(levels)), [f"level {lv}" for lv in levels])
    ax.set_ylabel(f"{SUMMARY_METRICS.get(metric, metric)} (mean, 95% CI band)")
    if metric != "arrival_delay":
        ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    if title:
        ax.set_title(title)
    return save_figure(fig, path)
