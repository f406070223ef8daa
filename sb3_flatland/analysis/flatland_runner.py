"""Our evaluation against Flatland's own runner: the same controller on the same episode, played once by
:func:`sb3_flatland.evaluation.evaluate_episode` (what ``scripts/evaluate.py`` records) and once by Flatland's
``PolicyRunner`` through the adapter (:class:`~sb3_flatland.controllers.flatland_policy.ControllerPolicy`), its
trajectory replayed by Flatland's ``TrajectoryEvaluator``, and its metrics computed from what Flatland holds
(:func:`~sb3_flatland.controllers.flatland_policy.flatland_metrics`). :func:`compare_episode` is one episode,
:func:`runner_report` the markdown table of many.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
import time
import warnings
from pathlib import Path
from typing import Optional, Sequence

from flatland.evaluators.trajectory_evaluator import TrajectoryEvaluator

from sb3_flatland.controllers.flatland_policy import (
    OBSERVATION_BUILDER, ControllerPolicy, flatland_metrics, run_flatland_episode,
)
from sb3_flatland.evaluation import controller_name, episode_id, evaluate_episode
from sb3_flatland.levels import LevelLike, get_level, make_env
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.metrics import EpisodeMetrics
from sb3_flatland.sim.options import SimOptions

#: The metrics compared, in the report's order: every field of :class:`EpisodeMetrics` and the rates.
COMPARED = EpisodeMetrics.field_names()


def _same(a: float, b: float) -> bool:
    """Equal, NaN equal to NaN (the arrival delay of an episode in which no train arrived)."""
    return (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)) or a == b


def compare_episode(spec: str, level: LevelLike, seed: int, options: Optional[SimOptions] = None) -> dict:
    """One episode both ways; a row of the comparison.

    :param spec: a controller spec (:func:`~sb3_flatland.registry.make_controller`).
    :return: ``{"controller", "level", "seed", "ours": {metric: value}, "flatland": {metric: value}, "differ": [the
        metrics that differ], "replayed": True once Flatland's evaluator replayed the trajectory without complaint,
        "seconds_ours", "seconds_flatland"}``.
    :raises UnknownNameError: for an unknown controller.
    """
    options = SimOptions.of(options)
    lvl = get_level(level)
    name = controller_name(spec, options)
    start = time.perf_counter()
    ours = evaluate_episode(spec, lvl, seed, options).metrics.as_dict()
    seconds_ours = time.perf_counter() - start
    start = time.perf_counter()
    with warnings.catch_warnings(), tempfile.TemporaryDirectory() as folder:
        warnings.simplefilter("ignore")
        policy = ControllerPolicy(lambda: make_controller(spec), options)
        ep_id = episode_id(name, lvl.name, seed)
        trajectory = run_flatland_episode(policy, make_env(lvl, seed, obs_builder=OBSERVATION_BUILDER()),
                                          Path(folder), ep_id)
        theirs = flatland_metrics(policy, trajectory).as_dict()
        # Flatland's own check: a fresh env stepped with the trajectory's actions reproduces its positions at every
        # step and its success rate (it raises AssertionError otherwise).
        with contextlib.redirect_stdout(io.StringIO()):  # it prints its success line; the report has it
            TrajectoryEvaluator(trajectory).evaluate(tqdm_kwargs={"disable": True})
    return {
        "controller": name, "level": lvl.name, "seed": int(seed), "ours": ours, "flatland": theirs,
        "differ": [k for k in COMPARED if not _same(ours[k], theirs[k])], "replayed": True,
        "seconds_ours": seconds_ours, "seconds_flatland": time.perf_counter() - start,
    }


def compare_task(task: tuple) -> dict:
    """:func:`compare_episode` of ``(spec, level, seed, options)`` (a top-level function, for the workers)."""
    return compare_episode(*task)


def runner_report(rows: Sequence[dict], command: str, revision: str) -> str:
    """The comparison as markdown: per controller and level, the episodes, the mean success both ways, the episodes
    whose metrics all agree, and the metrics that differed anywhere; then the command and revision that made it.

    :param command: the command line (:func:`sb3_flatland.cli.command_line`).
    :param revision: the git revision (:func:`sb3_flatland.reporting.git_revision`).
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["level"]), []).append(r)
    lines = [
        "# Our evaluation against Flatland's PolicyRunner",
        "",
        "Each episode played twice: by `scripts/evaluate.py`'s runner (`evaluate_episode`), and by Flatland's own "
        "`PolicyRunner` through the adapter (`sb3_flatland.controllers.flatland_policy.ControllerPolicy`), its "
        "trajectory then replayed by Flatland's `TrajectoryEvaluator` (which asserts every position at every step and "
        "the success rate). The Flatland-side metrics are computed from Flatland's env and trajectory: arrivals, "
        "latest arrivals, malfunctions and timesteps from the env Flatland stepped, departures from the trajectory's "
        "positions, the reward from its rewards; deadlocks (Flatland has none) and decision counts are our "
        "simulator's. Compared: " + ", ".join(f"`{m}`" for m in COMPARED) + ".",
        "",
        "| controller | level | episodes | success (evaluate.py) | success (PolicyRunner) | episodes identical | "
        "metrics that differ | replayed by TrajectoryEvaluator | s/episode (evaluate.py / PolicyRunner + replay) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (controller, level), rs in groups.items():
        n = len(rs)
        differ = sorted({k for r in rs for k in r["differ"]})
        lines.append(
            f"| {controller} | {level} | {n} | {sum(r['ours']['success_rate'] for r in rs) / n:.3f} | "
            f"{sum(r['flatland']['success_rate'] for r in rs) / n:.3f} | {sum(not r['differ'] for r in rs)} / {n} | "
            f"{', '.join(differ) or 'none'} | {sum(r['replayed'] for r in rs)} / {n} | "
            f"{sum(r['seconds_ours'] for r in rs) / n:.2f} / {sum(r['seconds_flatland'] for r in rs) / n:.2f} |")
    total = len(rows)
    same = sum(not r["differ"] for r in rows)
    lines += ["", f"{same} of {total} episodes identical in every compared metric.", "",
              f"Command: `{command}`", "", f"Git revision: `{revision}`", ""]
    return "\n".join(lines)


__all__ = ["COMPARED", "compare_episode", "compare_task", "runner_report"]
