"""Validation curves of training runs: the ``evaluations.npz`` that SB3's eval callback writes, and the
``curve.csv`` / ``curve.md`` / ``curve.png`` of the imitation loops (one writer for the loop and the recipe)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from sb3_flatland.errors import ResultsFileError


#: What a validation curve can show: the key of ``evaluations.npz`` and the axis label.
CURVE_METRICS = {"return": ("results", "validation return"), "success": ("successes", "validation success rate")}


def load_curve(run_dir: Path | str, metric: str = "return") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(timesteps int64 ``[k]``, mean float64 ``[k]``, std float64 ``[k]``) of the validation return or success rate
    (``metric``, a key of :data:`CURVE_METRICS`) over the validation episodes of each evaluation.

    :raises ResultsFileError: if ``run_dir/evaluations.npz`` is missing, not an eval-callback log, or (for
        ``success``) from a run whose episodes did not report success (runs before the views did).
    """
    if metric not in CURVE_METRICS:
        raise ResultsFileError(f"unknown curve metric {metric!r}; known: {', '.join(CURVE_METRICS)}")
    key = CURVE_METRICS[metric][0]
    path = Path(run_dir) / "evaluations.npz"
    if not path.is_file():
        raise ResultsFileError(f"{path} does not exist (a run folder of scripts/train_sb3.py has one)")
    with np.load(path) as log:
        if not {"timesteps", "results"} <= set(log.files):
            raise ResultsFileError(f"{path} is not an evaluation log (needs 'timesteps' and 'results')")
        if key not in log.files or log[key].size == 0:
            raise ResultsFileError(f"{path} has no {metric} per episode (the run predates it); plot its return instead")
        steps = log["timesteps"].astype(np.int64)
        values = np.asarray(log[key], dtype=np.float64).reshape(len(steps), -1)
    return steps, values.mean(axis=1), values.std(axis=1)


def curves_table(runs: Mapping[str, Path | str], metric: str = "return") -> str:
    """Markdown table: per run, its evaluations, the best one (decisions, mean ± std of ``metric``), the last, and
    how far the last is below the best."""
    lines = [f"| run | evaluations | best at [decisions] | best {metric} | last at [decisions] | last {metric} | last - best |",
             "|---|---|---|---|---|---|---|"]
    for label, run_dir in runs.items():
        steps, mean, std = load_curve(run_dir, metric)
        # SB3's eval callback keeps the first of equal best means as best_model.zip.
        b = int(np.argmax(mean))
        lines.append(f"| {label} | {len(steps)} | {steps[b]} | {mean[b]:.2f} ± {std[b]:.2f} | {steps[-1]} | "
                     f"{mean[-1]:.2f} ± {std[-1]:.2f} | {mean[-1] - mean[b]:+.2f} |")
    return "\n".join(lines)


def plot_curves(runs: Mapping[str, Path | str], path: Path | str, title: str = "", metric: str = "return") -> Path:
    """One line per run (label -> run folder): mean validation return (or success rate) vs decisions, ±1 std band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_flatland.reporting import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, run_dir in runs.items():
        steps, mean, std = load_curve(run_dir, metric)
        (line,) = ax.plot(steps, mean, marker="o", ms=3, label=label)
        ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("decisions trained on")
    ax.set_ylabel(f"{CURVE_METRICS[metric][1]} (mean over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return save_figure(fig, path)


def write_iteration_curve(run_dir: Path, rows: Sequence[dict], fields: Sequence[str],
                          columns: Sequence[tuple[str, Callable[[dict], object]]], heading: Callable[[int, float], str],
                          footer: str, plot: Callable[[Path, Sequence[dict]], None]) -> None:
    """``RUN_DIR/curve.csv`` (``fields`` of every row), then, for rows, ``curve.md`` and ``curve.png``.

    :param columns: the markdown table's (header, cell of a row) in order.
    :param heading: ``(n_rows, wall seconds) -> text`` of ``curve.md`` above the table (title and note).
    :param footer: text below the table.
    :param plot: draws ``curve.png`` from the rows.

    The wall time is the sum of the rows' ``collect_s``, ``bc_s`` and ``validate_s``.
    """
    with (run_dir / "curve.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    if not rows:
        return
    lines = ["| " + " | ".join(h for h, _ in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(str(cell(r)) for _, cell in columns) + " |" for r in rows]
    wall = sum(float(r["collect_s"]) + float(r["bc_s"]) + float(r["validate_s"]) for r in rows)
    (run_dir / "curve.md").write_text(heading(len(rows), wall) + "\n".join(lines) + footer)
    plot(run_dir / "curve.png", rows)


def iteration_label(row: dict) -> str:
    """A row's iteration, ``start`` for the starting models (iteration -1)."""
    return "start" if int(row["iteration"]) < 0 else row["iteration"]
