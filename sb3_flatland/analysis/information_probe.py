"""The information probe: does the student lack *information* (who will be where, when) or capacity and data?

The expert (``pp_decisions`` by default, or another planner of its family, e.g. ``rescheduler``; shielded) drives both
layers; at every decision with a choice the probe records
what each candidate input would show the student, and the expert's answer. One MLP per layer (levels pooled) is
fitted per *variant*, a set of inputs, and measured twice: held-out accuracy on episodes of seeds it did not see
(the expert's states, as behavioural cloning sees them), and roll-out success when it drives both layers itself
under the shield (its own states).

The inputs (:data:`~sb3_flatland.observations.student_inputs.INPUTS`: ``paper``, ``forecast``, ``forecast_wait``,
``oracle_wait``, ``oracle_action``) are described in :mod:`sb3_flatland.observations.student_inputs`; the MLPs are
:mod:`sb3_flatland.nets.student`'s.

A variant with an oracle input runs the expert beside it in its roll-outs (the plan follows the student's states:
``pp_decisions`` repairs and replans when trains leave it), so the oracle rows are what the student would reach if
it could see the plan. If ``oracle_wait`` lifts the student close to the expert, timing is what it lacks and the
forecast is the remedy; if not, capacity or data is.

Layout of ``OUT/`` (every stage resumes: finished episodes, fitted models and roll-outs are kept):
``episodes/L{level}_s{seed}.npz`` (one per expert episode), ``models/{variant}__{layer}.pt``, ``heldout.csv``
(per variant and layer), ``rollouts.csv`` (evaluation records, :func:`~sb3_flatland.evaluation.evaluate`).
"""

from __future__ import annotations

import csv
import functools
import json
import os
import warnings
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from sb3_flatland.controllers.plan_reading import PlanReadingController
from sb3_flatland.controllers.pp_decisions import PPDecisionController
from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.levels import LevelLike, get_level, make_env
from sb3_flatland.nets.student import FittedStudent, fit, predict
from sb3_flatland.observations.student_inputs import (
    INPUTS, LAYERS, DecisionInputs, informative, padded_mask,
)
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.decisions import N_ACTIONS, Decision, DecisionKind
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

#: The variants: name -> inputs. ``paper`` is the student today.
VARIANTS: dict[str, tuple[str, ...]] = {
    "paper": ("paper",),
    "paper+forecast": ("paper", "forecast"),
    "paper+forecast+forecast_wait": ("paper", "forecast", "forecast_wait"),
    "paper+oracle_wait": ("paper", "oracle_wait"),
    "paper+forecast+oracle_wait": ("paper", "forecast", "oracle_wait"),
    "paper+oracle_action": ("paper", "oracle_action"),
}
#: The simulator options of every probe episode: the shield, the default decision set.
PROBE_OPTIONS = SimOptions(shield=True)
#: The expert unless another is named (:func:`check_expert`).
EXPERT = "pp_decisions"


class InformationProbeError(Sb3FlatlandError, ValueError):
    """An unknown variant or input, or a probe folder without what a stage needs."""


def check_variants(names: Sequence[str]) -> list[str]:
    """The variants named, checked.

    :raises InformationProbeError: for an unknown one.
    """
    bad = [n for n in names if n not in VARIANTS]
    if bad:
        raise InformationProbeError(f"unknown probe variant(s) {', '.join(map(repr, bad))}; known: {', '.join(VARIANTS)}")
    return list(names)


def make_expert(name: str = EXPERT) -> PPDecisionController:
    """The expert ``name`` (a registry name): a planner of the ``pp_decisions`` family answering both layers.

    :raises InformationProbeError: for another kind of controller (the oracle inputs read a plan).
    :raises UnknownNameError: for an unknown name.
    """
    expert = make_controller(name)
    if not isinstance(expert, PPDecisionController) or set(expert.kinds) != set(LAYERS.values()):
        raise InformationProbeError(f"the probe's expert must be a planner answering both layers (pp_decisions, "
                                    f"pp_decisions_told, rescheduler, ...), not {name!r}")
    return expert


def check_expert(folder: Path | str, name: str) -> str:
    """``name`` if it is an expert (:func:`make_expert`) and the probe folder ``folder`` holds no other expert's
    episodes; records it there (``expert.txt``).

    :raises InformationProbeError: for a folder made with another expert, or a name that is not an expert.
    """
    make_expert(name)
    folder = Path(folder)
    marker = folder / "expert.txt"
    held = marker.read_text().strip() if marker.is_file() else (EXPERT if (folder / "episodes").is_dir() else None)
    if held is not None and held != name:
        raise InformationProbeError(f"{folder} holds the probe of expert {held!r}, not {name!r}: give it another --work")
    folder.mkdir(parents=True, exist_ok=True)
    marker.write_text(name + "\n")
    return name


# -------------------------------------------------------------- collection
def episode_path(folder: Path, level: LevelLike, seed: int) -> Path:
    return Path(folder) / f"L{get_level(level).name}_s{int(seed)}.npz"


def collect_episode(level: LevelLike, seed: int, folder: Path | str, expert: str = EXPERT) -> Path:
    """Play one shielded episode of ``expert`` (:func:`make_expert`) and store every input, mask and label of its
    informative decisions.

    Keys ``{layer}__{input}`` (float32 ``[n, F]``), ``{layer}__mask`` (bool ``[n, A]``), ``{layer}__label``
    (int64 ``[n]``) for both layers, and ``meta`` (JSON: level, seed, the episode's metrics). Written atomically; a
    finished episode is not played again.
    """
    path = episode_path(Path(folder), level, seed)
    if path.is_file() and _has_every_input(path):
        return path
    lvl = get_level(level)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(make_env(lvl, seed), options=PROBE_OPTIONS)
        expert = make_expert(expert)
        expert.reset(sim)
        inputs = DecisionInputs(sim, planner=expert)
        rows: dict[str, dict[str, list]] = {layer: {k: [] for k in (*INPUTS, "mask", "label")} for layer in LAYERS}
        while not sim.done:
            pending = sim.pending
            if not pending:
                sim.step({})
                continue
            answers = expert.act(sim, pending)
            for layer, kind in LAYERS.items():
                ds = informative([d for d in pending if d.kind == kind])
                if not ds:
                    continue
                x = inputs.build(kind, ds, INPUTS, answers)
                widths = _widths(inputs, kind, ds[:1], answers)
                lo = 0
                for name, w in zip(INPUTS, widths):
                    rows[layer][name].append(x[:, lo: lo + w])
                    lo += w
                rows[layer]["mask"].append(np.stack([padded_mask(d) for d in ds]))
                rows[layer]["label"].append(np.array([answers[d.handle] for d in ds], dtype=np.int64))
            sim.step(answers)
    arrays: dict[str, np.ndarray] = {}
    for layer, parts in rows.items():
        for key, chunks in parts.items():
            if chunks:
                arrays[f"{layer}__{key}"] = np.concatenate(chunks)
    metrics = sim.metrics().as_dict()
    arrays["meta"] = np.array(json.dumps({"level": lvl.name, "seed": int(seed), "expert": expert.name,
                                          "metrics": metrics}))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return path


def _has_every_input(path: Path) -> bool:
    """Whether a stored episode holds every input of :data:`INPUTS` (one of an older probe is collected again)."""
    with np.load(path, allow_pickle=False) as z:
        return all(f"{layer}__{name}" in z.files for layer in LAYERS if f"{layer}__label" in z.files for name in INPUTS)


def _widths(inputs: DecisionInputs, kind: DecisionKind, ds: Sequence[Decision], answers: dict[int, int]) -> list[int]:
    return [inputs.build(kind, ds, (name,), answers).shape[1] for name in INPUTS]


def _collect_task(task: tuple) -> str:
    return str(collect_episode(*task))


def load_layer(paths: Sequence[Path], layer: str, inputs: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(float32 ``[n, F]`` inputs side by side, bool ``[n, 3]`` masks, int64 ``[n]`` labels) of one layer over the
    episodes at ``paths``."""
    xs, masks, labels = [], [], []
    for p in paths:
        with np.load(p, allow_pickle=False) as z:
            if f"{layer}__label" not in z.files:
                continue
            xs.append(np.concatenate([z[f"{layer}__{name}"] for name in inputs], axis=1))
            masks.append(z[f"{layer}__mask"])
            labels.append(z[f"{layer}__label"])
    if not labels:
        raise InformationProbeError(f"no {layer} decisions in {len(paths)} episode(s)")
    return np.concatenate(xs), np.concatenate(masks), np.concatenate(labels)


def scores(answer: np.ndarray, label: np.ndarray, n_actions: int) -> dict[str, float]:
    """Accuracy, balanced accuracy (mean recall over the actions that occur) and recall / precision per action."""
    out: dict[str, float] = {"n": float(len(label)), "accuracy": float(np.mean(answer == label)) if len(label) else float("nan")}
    recalls = []
    for a in range(n_actions):
        is_a = label == a
        said_a = answer == a
        out[f"recall_{a}"] = float(np.mean(said_a[is_a])) if is_a.any() else float("nan")
        out[f"precision_{a}"] = float(np.mean(is_a[said_a])) if said_a.any() else float("nan")
        out[f"share_{a}"] = float(np.mean(is_a)) if len(label) else float("nan")
        if is_a.any():
            recalls.append(out[f"recall_{a}"])
    out["balanced_accuracy"] = float(np.mean(recalls)) if recalls else float("nan")
    return out


# ---------------------------------------------------------------- roll-outs
class ProbeStudent(PlanReadingController):
    """A fitted variant driving both layers (:class:`~sb3_flatland.controllers.plan_reading.PlanReadingController`),
    the expert beside it where its inputs read the plan.

    :param models: ``{"dispatch": path, "routing": path}`` of :class:`FittedStudent` files.
    :param name: label in result files.
    :param expert: the expert run beside it for the oracle inputs (:func:`make_expert`).
    """

    def __init__(self, models: dict[str, Path | str], name: str, expert: str = EXPERT) -> None:
        self.expert = expert
        super().__init__(models, planner=functools.partial(make_expert, expert), name=name)


class StudentFactory:
    """A picklable factory of :class:`ProbeStudent` for :func:`~sb3_flatland.evaluation.evaluate`'s workers; its
    ``__name__`` is the records' controller name (``probe:VARIANT``)."""

    def __init__(self, folder: Path | str, variant: str, expert: str = EXPERT) -> None:
        self.models = {layer: str(model_path(Path(folder), variant, layer)) for layer in LAYERS}
        self.expert = expert
        self.__name__ = f"probe:{variant}"

    def __call__(self) -> ProbeStudent:
        return ProbeStudent(self.models, self.__name__, self.expert)


def model_path(folder: Path, variant: str, layer: str) -> Path:
    return Path(folder) / "models" / f"{variant}__{layer}.pt"


# ------------------------------------------------------------------ stages
HELDOUT_FIELDS = ["variant", "layer", "n", "accuracy", "balanced_accuracy", "recall_0", "recall_1", "recall_2",
                  "precision_0", "precision_1", "precision_2", "share_0", "share_1", "share_2", "train_accuracy"]


def fit_variants(folder: Path, variants: Sequence[str], train: Sequence[Path], test: Sequence[Path],
                 epochs: int = 20, hidden: Sequence[int] = (256, 256), progress=None) -> list[dict]:
    """Fit every variant's two MLPs on ``train`` episodes (kept fits are reused) and score them on ``test``.

    :return: the rows of ``heldout.csv`` (rewritten).
    """
    rows = []
    for variant in check_variants(variants):
        inputs = VARIANTS[variant]
        for layer in LAYERS:
            path = model_path(folder, variant, layer)
            x, m, y = load_layer(train, layer, inputs)
            if path.is_file() and FittedStudent.load(path).inputs == tuple(inputs):
                student = FittedStudent.load(path)
            else:
                student = fit(x, m, y, inputs, epochs=epochs, hidden=hidden)
                student.save(path)
            xt, mt, yt = load_layer(test, layer, inputs)
            row = {"variant": variant, "layer": layer, **scores(predict(student, xt, mt), yt, N_ACTIONS[LAYERS[layer]])}
            row["train_accuracy"] = float(np.mean(predict(student, x, m) == y))
            rows.append({k: row.get(k, "") for k in HELDOUT_FIELDS})
            if progress is not None:
                progress(f"{variant} {layer}: held-out accuracy {row['accuracy']:.3f}, balanced {row['balanced_accuracy']:.3f}")
    with (folder / "heldout.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HELDOUT_FIELDS)
        w.writeheader()
        w.writerows(rows)
    return rows


def collect(folder: Path, levels: Sequence[LevelLike], seeds: Sequence[int], workers: int = 1,
            progress: bool = False, expert: str = EXPERT) -> list[Path]:
    """Every (level, seed) episode of ``expert`` in ``folder/episodes`` (finished ones kept), in parallel.

    :raises InformationProbeError: for a folder of another expert's episodes (:func:`check_expert`).
    """
    from sb3_flatland.parallel import init_worker, run_tasks

    check_expert(folder, expert)
    episodes = Path(folder) / "episodes"
    tasks = [(lv, s, episodes, expert) for lv in levels for s in seeds
             if not (episode_path(episodes, lv, s).is_file() and _has_every_input(episode_path(episodes, lv, s)))]
    results = run_tasks(_collect_task, tasks, workers, initializer=init_worker, order=lambda t: -get_level(t[0]).n_trains)
    if progress:
        from tqdm import tqdm

        results = tqdm(results, total=len(tasks), desc="expert episodes", unit="ep")
    for _ in results:
        pass
    return [episode_path(episodes, lv, s) for lv in levels for s in seeds]


def heldout_table(rows: Sequence[dict]) -> str:
    """Markdown: per variant, held-out accuracy of both layers (accuracy, balanced accuracy, the key actions)."""
    by = {(r["variant"], r["layer"]): r for r in rows}
    variants = list(dict.fromkeys(r["variant"] for r in rows))

    def f(v) -> str:
        return "" if v in ("", None) or (isinstance(v, float) and np.isnan(v)) else f"{float(v):.3f}"

    lines = ["| variant | dispatch accuracy | dispatch balanced | Dispatch recall | Dispatch precision | routing accuracy "
             "| routing balanced | Stop recall | Stop precision | Deviate recall | train accuracy (dispatch / routing) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for v in variants:
        d, r = by.get((v, "dispatch"), {}), by.get((v, "routing"), {})
        lines.append(f"| {v} | {f(d.get('accuracy'))} | {f(d.get('balanced_accuracy'))} | {f(d.get('recall_0'))} | "
                     f"{f(d.get('precision_0'))} | {f(r.get('accuracy'))} | {f(r.get('balanced_accuracy'))} | "
                     f"{f(r.get('recall_2'))} | {f(r.get('precision_2'))} | {f(r.get('recall_1'))} | "
                     f"{f(d.get('train_accuracy'))} / {f(r.get('train_accuracy'))} |")
    return "\n".join(lines)


def gap_closed(summary: Sequence[dict], variant: str, floor: str, ceiling: str, level: str) -> Optional[float]:
    """(variant - floor) / (ceiling - floor) of mean success at ``level`` (None where the gap is 0 or a row is missing)."""
    means = {(s["controller"], str(s["level"])): s["success_rate_mean"] for s in summary}
    try:
        v, lo, hi = means[(variant, level)], means[(floor, level)], means[(ceiling, level)]
    except KeyError:
        return None
    return None if abs(hi - lo) < 1e-9 else (v - lo) / (hi - lo)
