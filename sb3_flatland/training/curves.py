"""Validation curves of training runs: the ``evaluations.npz`` that SB3's eval callback writes."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from sb3_flatland.errors import ResultsFileError


def load_curve(run_dir: Path | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(timesteps int64 ``[k]``, mean float64 ``[k]``, std float64 ``[k]``) of the validation return.

    :raises ResultsFileError: if ``run_dir/evaluations.npz`` is missing or not an eval-callback log.
    """
    path = Path(run_dir) / "evaluations.npz"
    if not path.is_file():
        raise ResultsFileError(f"{path} does not exist (a run folder of scripts/train_sb3.py has one)")
    with np.load(path) as log:
        if not {"timesteps", "results"} <= set(log.files):
            raise ResultsFileError(f"{path} is not an evaluation log (needs 'timesteps' and 'results')")
        steps = log["timesteps"].astype(np.int64)
        results = np.asarray(log["results"], dtype=np.float64).reshape(len(steps), -1)
    return steps, results.mean(axis=1), results.std(axis=1)


def curves_table(runs: Mapping[str, Path | str]) -> str:
    """Markdown table: per run, its evaluations, the best one (decisions, mean ± std return) and the last."""
    lines = ["| run | evaluations | best at [decisions] | best return | last at [decisions] | last return |",
             "|---|---|---|---|---|---|"]
    for label, run_dir in runs.items():
        steps, mean, std = load_curve(run_dir)
        # SB3's eval callback keeps the first of equal best means as best_model.zip.
        b = int(np.argmax(mean))
        lines.append(f"| {label} | {len(steps)} | {steps[b]} | {mean[b]:.2f} ± {std[b]:.2f} | {steps[-1]} | {mean[-1]:.2f} ± {std[-1]:.2f} |")
    return "\n".join(lines)


def plot_curves(runs: Mapping[str, Path | str], path: Path | str, title: str = "") -> Path:
    """One line per run (label -> run folder): mean validation return vs decisions, ±1 std band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_flatland.reporting import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, run_dir in runs.items():
        steps, mean, std = load_curve(run_dir)
        (line,) = ax.plot(steps, mean, marker="o", ms=3, label=label)
        ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("decisions trained on")
    ax.set_ylabel("validation return (mean over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return save_figure(fig, path)
