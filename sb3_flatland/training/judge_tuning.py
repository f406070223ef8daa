"""Choosing a judge's release threshold and margin per train count, on validation seeds of each level.

The threshold and margin trade trains cancelled against trains stuck on the map, and the best trade moves with the
density: where few trains share the map, releasing nearly every train wins; with 80 trains the judge should overrule
the conflict-aware rule only when it is sure. The training loop (:mod:`sb3_flatland.training.judge`) picks one setting
for every level, on 10 validation seeds. :class:`JudgeTuning` plays each (threshold, margin) of a grid behind the
router on the validation seeds of each level and saves the judge with the best setting of each level, keyed by the
level's train count (:attr:`~sb3_flatland.nets.judge.JudgeNet.by_trains`).

The run folder holds ``config.yml`` (with the command), ``episodes.csv`` (one row per episode played: an interrupted
run resumes from it), ``tuned.judge``, and ``settings.md`` / ``settings.png``: mean validation success of every
setting at every level, the chosen ones marked.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
import numpy as np
import yaml

from sb3_flatland.levels import get_level, validation_seeds
from sb3_flatland.nets.judge import load_judge, save_judge
from sb3_flatland.registry import resolve_partner
from sb3_flatland.reporting import provenance, save_figure
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.training.judge import JudgeEpisode, best_setting, check_run_folder, play_episodes

#: Columns of ``episodes.csv``.
EPISODE_COLUMNS = ("level", "seed", "threshold", "margin", "success_rate", "cancelled_rate", "stuck_rate",
                   "deadlock_rate", "elapsed_steps")


@dataclass(frozen=True)
class TuningConfig:
    """A tuning run.

    :param judge: the saved judge to tune (``*.judge``).
    :param router: the routing part it dispatches for (a partner spec).
    :param levels: level names; their train counts must differ (each keys one setting).
    :param validation_seeds: validation seeds per level (900, 901, ...).
    :param thresholds: the threshold grid, values in [0, 1].
    :param margins: the margin grid, values in [0, 1]. Margin 1 keeps the conflict-aware rule's answers (the
        trains taken in the judge's order) whatever the threshold, so it is played once, with the first threshold.
    :param decision_set: the simulator's decision set.
    :param shield: run the simulator under the shield.
    """

    judge: str
    router: str = "greedy"
    levels: tuple = ("0", "1", "2", "3", "4")
    validation_seeds: int = 50
    thresholds: tuple = (0.3, 0.4, 0.5, 0.6)
    margins: tuple = (0.0, 0.1, 0.2, 0.3, 1.0)
    decision_set: str = "signals"
    shield: bool = True

    def __post_init__(self) -> None:
        for name in ("thresholds", "margins"):
            grid = getattr(self, name)
            if not grid or not all(0.0 <= float(t) <= 1.0 for t in grid):
                raise ValueError(f"{name} {grid!r} must be a non-empty list of values in [0, 1]")
        if not self.levels:
            raise ValueError("no levels to tune on")
        counts = [get_level(level).n_trains for level in self.levels]
        if len(set(counts)) < len(counts):
            raise ValueError(f"levels {', '.join(map(str, self.levels))} have {counts} trains: each level keys its "
                             "setting by its train count, so the counts must differ")
        validation_seeds(self.validation_seeds)
        self.options  # checks the decision set
        load_judge(self.judge)  # PartnerModelError for a file that is not a judge, before any episode
        resolve_partner(self.router, DecisionKind.ROUTING)

    @property
    def options(self) -> SimOptions:
        """The simulator's options of the run."""
        return SimOptions(self.decision_set, self.shield)

    @property
    def settings(self) -> list[tuple[float, float]]:
        """The (threshold, margin) pairs played, in grid order."""
        out = []
        for t in self.thresholds:
            for m in self.margins:
                setting = (float(self.thresholds[0]) if m >= 1.0 else float(t), float(m))
                if setting not in out:
                    out.append(setting)
        return out

    def as_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


class JudgeTuning:
    """A resumable tuning run in ``out_dir`` (see the module docstring).

    :param config: the run's :class:`TuningConfig`.
    :param workers: episode processes (:func:`~sb3_flatland.parallel.run_tasks`).
    :param backend: ``local`` or ``ray``.
    :param progress: show a progress bar.
    :param command: the command line recorded in ``config.yml`` and ``settings.md``.
    """

    def __init__(self, config: TuningConfig, out_dir: Path | str, workers: int = 1, backend: str = "local",
                 progress: bool = True, command: str = "") -> None:
        self.config, self.out = config, Path(out_dir)
        self.workers, self.backend, self.progress, self.command = workers, backend, progress, command

    @property
    def episodes_path(self) -> Path:
        return self.out / "episodes.csv"

    def _played(self) -> list[dict]:
        if not self.episodes_path.is_file():
            return []
        with self.episodes_path.open(newline="") as f:
            return list(csv.DictReader(f))

    def tasks(self) -> list[JudgeEpisode]:
        """The episodes of the grid not in ``episodes.csv`` yet."""
        c, settings = self.config, self.config.settings
        done = {(r["level"], int(r["seed"]), float(r["threshold"]), float(r["margin"])) for r in self._played()}
        return [JudgeEpisode(c.router, str(level), seed, c.options, c.judge, t, margin=m)
                for level in c.levels for seed in validation_seeds(c.validation_seeds) for t, m in settings
                if (str(level), seed, t, m) not in done]

    def play(self) -> None:
        """Play the missing episodes, each appended to ``episodes.csv`` as it ends."""
        tasks = self.tasks()
        if not tasks:
            return
        new = not self.episodes_path.is_file()
        with self.episodes_path.open("a", newline="") as f:
            writer = csv.writer(f)
            if new:
                writer.writerow(EPISODE_COLUMNS)
            for res in play_episodes(tasks, "tuning", self.workers, self.backend, self.progress):
                m, t = res.metrics, res.task
                writer.writerow([t.level, t.seed, t.threshold, t.margin, m["success_rate"], m["cancelled_rate"],
                                 m["stuck_rate"], m["deadlock_rate"], m["elapsed_steps"]])
                f.flush()  # an interrupted run keeps every episode that ended

    def scores(self) -> dict[str, dict[tuple[float, float], dict[str, float]]]:
        """``{level: {(threshold, margin): {metric: mean over the seeds}}}`` of the episodes played."""
        c = self.config
        seeds, levels, settings = set(validation_seeds(c.validation_seeds)), set(map(str, c.levels)), set(c.settings)
        got: dict = defaultdict(lambda: defaultdict(list))
        for r in self._played():
            key = (float(r["threshold"]), float(r["margin"]))
            if r["level"] in levels and int(r["seed"]) in seeds and key in settings:
                got[r["level"]][key].append(r)
        metrics = EPISODE_COLUMNS[4:8]
        return {lv: {tm: {k: float(np.mean([float(r[k]) for r in rows])) for k in metrics}
                     for tm, rows in per.items()} for lv, per in got.items()}

    def run(self) -> Path:
        """Play what is missing, choose each level's setting and save ``tuned.judge``; return its path."""
        c = self.config
        check_run_folder(self.out, c.as_dict(), self.command)
        self.play()
        scores = self.scores()
        chosen = {str(lv): best_setting({tm: s["success_rate"] for tm, s in scores[str(lv)].items()})
                  for lv in c.levels}
        net, meta = load_judge(c.judge)
        net.by_trains = {get_level(lv).n_trains: chosen[lv] for lv in chosen}
        path = save_judge(net, self.out / "tuned.judge", {
            **meta, "tuned_from": c.judge, "tuning": {"router": c.router, "validation_seeds": c.validation_seeds,
                                                      "chosen": {lv: list(tm) for lv, tm in chosen.items()}}})
        revision = (yaml.safe_load((self.out / "config.yml").read_text()) or {}).get("git_revision", "")
        (self.out / "settings.md").write_text(settings_report(scores, chosen, c, self.command, revision))
        plot_settings({str(lv): scores[str(lv)] for lv in c.levels}, chosen, self.out / "settings.png",
                      f"judge behind {c.router}: validation success")
        return path


def settings_report(scores: dict, chosen: dict, config: TuningConfig, command: str, revision: str = "") -> str:
    """Markdown: mean validation success of every setting (rows) at every level (columns), the chosen one in bold,
    then each level's chosen setting with its cancelled and stuck shares.

    :param revision: the git revision the episodes were played at (default: the current one).
    """
    levels = [str(lv) for lv in config.levels]
    head = (f"# Judge settings per level: `{config.judge}` behind {config.router}\n\n"
            f"Mean success over validation seeds 900-{899 + config.validation_seeds} per level"
            f"{' under the shield' if config.shield else ''}; in bold, the setting each level keeps (ties: the "
            "larger margin, then the lower threshold). Margin 1 keeps the conflict-aware rule's answers, the trains "
            "taken in the judge's order.\n\n")
    lines = ["| threshold / margin | " + " | ".join(f"level {lv}" for lv in levels) + " |",
             "|---|" + "---|" * len(levels)]
    for tm in config.settings:
        cells = []
        for lv in levels:
            s = scores.get(lv, {}).get(tm)
            text = "" if s is None else f"{s['success_rate']:.3f}"
            cells.append(f"**{text}**" if chosen.get(lv) == tm else text)
        lines.append(f"| {tm[0]:g} / {tm[1]:g} | " + " | ".join(cells) + " |")
    chosen_lines = ["| level | trains | threshold | margin | success | cancelled | stuck |", "|---|---|---|---|---|---|---|"]
    for lv in levels:
        t, m = chosen[lv]
        s = scores[lv][(t, m)]
        chosen_lines.append(f"| {lv} | {get_level(lv).n_trains} | {t:g} | {m:g} | {s['success_rate']:.3f} | "
                            f"{s['cancelled_rate']:.3f} | {s['stuck_rate']:.3f} |")
    return (head + "\n".join(lines) + "\n\n## Chosen\n\n" + "\n".join(chosen_lines) + "\n\n"
            + provenance(command, [revision]) + "\n")


def plot_settings(scores: dict, chosen: dict, path: Path, title: str) -> Path:
    """One panel per level (in ``scores``' order): validation success against the margin, one line per threshold,
    margin 1 (the rule's answers) as a dashed line, the chosen setting circled; saved as ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = list(scores)
    fig, axes = plt.subplots(1, len(levels), figsize=(3.0 * len(levels), 3.2), sharey=True, squeeze=False)
    for ax, lv in zip(axes[0], levels):
        by_threshold: dict[float, list] = defaultdict(list)
        rule = None
        for (t, m), s in sorted(scores[lv].items(), key=lambda kv: (kv[0][0], kv[0][1])):
            if m >= 1.0:
                rule = s["success_rate"]
            else:
                by_threshold[t].append((m, s["success_rate"]))
        for t, points in by_threshold.items():
            ax.plot(*zip(*points), marker="o", markersize=3, label=f"threshold {t:g}")
        if rule is not None:
            ax.axhline(rule, color="grey", linestyle="--", linewidth=1, label="margin 1 (the rule)")
        t, m = chosen[lv]
        # A chosen rule (margin 1) is circled on its dashed line at the largest margin drawn.
        ax.scatter([min(m, max((p[0] for pts in by_threshold.values() for p in pts), default=m))],
                   [scores[lv][(t, m)]["success_rate"]], s=120, facecolors="none", edgecolors="black", zorder=3)
        ax.set_title(f"level {lv}")
        ax.set_xlabel("margin")
    axes[0][0].set_ylabel("validation success rate")
    axes[0][-1].legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, path)

