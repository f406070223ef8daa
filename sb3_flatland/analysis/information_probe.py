"""The information probe: does the student lack *information* (who will be where, when) or capacity and data?

The expert (``pp_decisions`` by default, or another planner of its family, e.g. ``rescheduler``; shielded) drives both
layers; at every decision with a choice the probe records
what each candidate input would show the student, and the expert's answer. One MLP per layer (levels pooled) is
fitted per *variant*, a set of inputs, and measured twice: held-out accuracy on episodes of seeds it did not see
(the expert's states, as behavioural cloning sees them), and roll-out success when it drives both layers itself
under the shield (its own states).

The inputs (:data:`INPUTS`), per decision:

- ``paper``: the paper's observation, flattened: MADS (float32 ``[565]`` at 80 slots: global 5, conflicts
  80 x 2 x 3, active mask 80) or MAPF (``paper`` layout, float32 ``[159]`` = 3 x 53);
- ``forecast``: :class:`~sb3_flatland.sim.forecast.Forecast` along the decision's move options, float32 ``[66]``;
- ``forecast_wait``: :class:`~sb3_flatland.planning.forecast_wait.ForecastWait`, the train's earliest conflict-free
  path around the forecast of the others (its wait before its next move, found, arrival slack), float32 ``[3]``;
- ``oracle_wait``: the expert's plan: timesteps until it moves this train next (/ 32, clipped to 1) and whether it
  has a plan for it, float32 ``[2]``;
- ``oracle_action``: the expert's answer itself, one-hot float32 ``[3]`` (the probe's ceiling: a student that
  copies it is the expert, so this row checks the pipeline, not the question).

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
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.pp_decisions import PPDecisionController
from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.levels import LevelLike, get_level, make_env
from sb3_flatland.observations.builders import DispatchObservation, RoutingObservation
from sb3_flatland.planning.forecast_wait import ForecastWait
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.decisions import N_ACTIONS, Decision, DecisionKind
from sb3_flatland.sim.forecast import Forecast
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

#: The inputs a variant draws on (module docstring).
INPUTS = ("paper", "forecast", "forecast_wait", "oracle_wait", "oracle_action")
#: The variants: name -> inputs. ``paper`` is the student today.
VARIANTS: dict[str, tuple[str, ...]] = {
    "paper": ("paper",),
    "paper+forecast": ("paper", "forecast"),
    "paper+forecast+forecast_wait": ("paper", "forecast", "forecast_wait"),
    "paper+oracle_wait": ("paper", "oracle_wait"),
    "paper+forecast+oracle_wait": ("paper", "forecast", "oracle_wait"),
    "paper+oracle_action": ("paper", "oracle_action"),
}
LAYERS = {"dispatch": DecisionKind.DISPATCH, "routing": DecisionKind.ROUTING}
#: Timesteps of planned wait that read as 1 (longer waits are clipped).
WAIT_NORM = 32.0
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


# ------------------------------------------------------------------- inputs
class DecisionInputs:
    """Builds every probe input for the decisions of one simulator.

    :param sim: the simulator.
    :param planner: the expert whose plan the oracle inputs read (None: no oracle inputs can be built). It must
        already have answered (or been asked about) the decisions of the current timestep, so its plan follows
        ``sim``.
    """

    def __init__(self, sim: Simulator, planner: Optional[PPDecisionController] = None) -> None:
        self.sim = sim
        self.planner = planner
        self.dispatch_obs = DispatchObservation(sim)
        self.routing_obs = RoutingObservation(sim, layout="paper")
        self.forecast = Forecast(sim)
        self._forecast_wait: Optional[ForecastWait] = None  # built on first use: it plans, the others only read

    @property
    def forecast_wait(self) -> ForecastWait:
        if self._forecast_wait is None:
            self._forecast_wait = ForecastWait(self.sim)
        return self._forecast_wait

    def paper(self, kind: DecisionKind, decisions: Sequence[Decision]) -> np.ndarray:
        """float32 ``[m, 565]`` (dispatch) or ``[m, 159]`` (routing): the paper's observations, flattened."""
        m = len(decisions)
        if kind == DecisionKind.DISPATCH:
            b = self.dispatch_obs.batch(decisions)
            return np.concatenate([b["global"].reshape(m, -1), b["conflicts"].reshape(m, -1),
                                   b["active_mask"].reshape(m, -1)], axis=1).astype(np.float32)
        return self.routing_obs.batch(decisions).reshape(m, -1).astype(np.float32)

    def oracle(self, decisions: Sequence[Decision], answers: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(float32 ``[m, 2]`` planned wait and has-plan, float32 ``[m, 3]`` the expert's answer one-hot).

        :param answers: the expert's answers to ``decisions`` at this timestep.
        :raises InformationProbeError: without a planner.
        """
        if self.planner is None:
            raise InformationProbeError("the oracle inputs need the expert's planner")
        sched = self.planner.planner.schedule
        now = self.sim.elapsed_steps
        wait = np.zeros((len(decisions), 2), dtype=np.float32)
        action = np.zeros((len(decisions), 3), dtype=np.float32)
        for i, d in enumerate(decisions):
            action[i, answers[d.handle]] = 1.0
            p = sched.paths[d.handle] if sched is not None else None
            if p is None:
                wait[i] = (1.0, 0.0)
                continue
            k = sched.progress[d.handle] + 1  # the next planned state (0: entering the map)
            if k >= len(p.times):
                wait[i] = (1.0, 0.0)
                continue
            # The plan enters the next state at times[k]; moving now would enter it at now + 1.
            wait[i] = (min(max(p.times[k] - now - 1, 0) / WAIT_NORM, 1.0), 1.0)
        return wait, action

    def build(self, kind: DecisionKind, decisions: Sequence[Decision], inputs: Sequence[str],
              answers: Optional[dict[int, int]] = None) -> np.ndarray:
        """float32 ``[m, F]``: the named inputs of ``decisions`` side by side, in the order given."""
        parts = []
        oracle = None
        for name in inputs:
            if name == "paper":
                parts.append(self.paper(kind, decisions))
            elif name == "forecast":
                parts.append(self.forecast.batch(decisions))
            elif name == "forecast_wait":
                parts.append(np.stack([self.forecast_wait.features(d.handle) for d in decisions]))
            elif name in ("oracle_wait", "oracle_action"):
                if oracle is None:
                    oracle = self.oracle(decisions, answers if answers is not None else {})
                parts.append(oracle[0] if name == "oracle_wait" else oracle[1])
            else:
                raise InformationProbeError(f"unknown probe input {name!r}; known: {', '.join(INPUTS)}")
        return np.concatenate(parts, axis=1)


def informative(decisions: Sequence[Decision]) -> list[Decision]:
    """The decisions with more than one allowed action (the others teach and test nothing)."""
    return [d for d in decisions if int(d.mask.sum()) > 1]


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
                rows[layer]["mask"].append(np.stack([_padded_mask(d) for d in ds]))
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


def _padded_mask(d: Decision) -> np.ndarray:
    """bool ``[3]``: the decision's mask, padded with False (dispatch decisions have two actions)."""
    out = np.zeros(3, dtype=bool)
    out[: len(d.mask)] = d.mask
    return out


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


# -------------------------------------------------------------------- fits
@dataclass
class FittedStudent:
    """One layer's MLP: weights and the input standardisation it was fitted with.

    :param inputs: the input names, in order.
    :param mean: float32 ``[F]``; :param scale: float32 ``[F]`` (standard deviation, 1 where constant).
    :param state: the torch ``state_dict`` of :func:`make_mlp`'s network.
    :param hidden: the hidden widths.
    """

    inputs: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    state: dict
    hidden: tuple[int, ...]

    def net(self):
        net = make_mlp(len(self.mean), self.hidden)
        net.load_state_dict(self.state)
        net.eval()
        return net

    def save(self, path: Path) -> None:
        import torch

        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save({"inputs": list(self.inputs), "mean": self.mean, "scale": self.scale, "state": self.state,
                    "hidden": list(self.hidden)}, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path | str) -> "FittedStudent":
        import torch

        d = torch.load(path, weights_only=False)
        return cls(tuple(d["inputs"]), d["mean"], d["scale"], d["state"], tuple(d["hidden"]))


def make_mlp(n_in: int, hidden: Sequence[int] = (256, 256)):
    """A ReLU MLP from ``n_in`` inputs to 3 logits (dispatch uses the first two)."""
    import torch.nn as nn

    layers: list = []
    for w in hidden:
        layers += [nn.Linear(n_in, w), nn.ReLU()]
        n_in = w
    layers.append(nn.Linear(n_in, 3))
    return nn.Sequential(*layers)


def masked_argmax(logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """int64 ``[n]``: the best allowed action per row."""
    return np.argmax(np.where(mask, logits, -np.inf), axis=1)


def fit(x: np.ndarray, mask: np.ndarray, label: np.ndarray, inputs: Sequence[str], epochs: int = 20,
        hidden: Sequence[int] = (256, 256), seed: int = 0, batch_size: int = 512, lr: float = 1e-3) -> FittedStudent:
    """Fit one layer's MLP by cross-entropy over the allowed actions (Adam, fixed epochs, seeded)."""
    import torch

    torch.set_num_threads(1)  # small nets: threads only contend with the roll-out workers beside them
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    mean = x.mean(axis=0).astype(np.float32)
    scale = x.std(axis=0).astype(np.float32)
    scale[scale < 1e-6] = 1.0
    xt = torch.as_tensor((x - mean) / scale, dtype=torch.float32)
    mt = torch.as_tensor(mask)
    yt = torch.as_tensor(label)
    net = make_mlp(x.shape[1], hidden)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n = len(label)
    for _ in range(epochs):
        order = torch.as_tensor(rng.permutation(n))
        for lo in range(0, n, batch_size):
            idx = order[lo: lo + batch_size]
            logits = net(xt[idx]).masked_fill(~mt[idx], -1e9)
            loss = torch.nn.functional.cross_entropy(logits, yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    return FittedStudent(tuple(inputs), mean, scale, state, tuple(hidden))


def predict(student: FittedStudent, x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """int64 ``[n]``: the student's deterministic answers."""
    import torch

    net = student.net()
    with torch.no_grad():
        logits = net(torch.as_tensor((x - student.mean) / student.scale, dtype=torch.float32)).numpy()
    return masked_argmax(logits, mask)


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
class ProbeStudent(Controller):
    """A fitted variant driving both layers: its MLPs answer the decisions with a choice (the others take their one
    allowed action). With oracle inputs it runs the expert beside it, whose plan follows the student's states and
    whose intended routes the shield checks, as they are ``pp_decisions``'.

    :param models: ``{"dispatch": path, "routing": path}`` of :class:`FittedStudent` files.
    :param name: label in result files.
    :param expert: the expert run beside it for the oracle inputs (:func:`make_expert`).
    """

    def __init__(self, models: dict[str, Path | str], name: str, expert: str = EXPERT) -> None:
        self.expert = expert
        self.students = {layer: FittedStudent.load(models[layer]) for layer in LAYERS}
        self._nets = {layer: s.net() for layer, s in self.students.items()}
        self.name = name
        self.needs_planner = any(n.startswith("oracle") for s in self.students.values() for n in s.inputs)
        self.planner: Optional[PPDecisionController] = None
        self.inputs: Optional[DecisionInputs] = None

    def reset(self, sim: Simulator) -> None:
        self.planner = None
        if self.needs_planner:
            self.planner = make_expert(self.expert)
            self.planner.reset(sim)
        self.inputs = DecisionInputs(sim, planner=self.planner)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        import torch

        if self.inputs is None or self.inputs.sim is not sim:
            self.reset(sim)
        answers = {d.handle: d.allowed()[0] for d in decisions}
        expert = self.planner.act(sim, decisions) if self.planner is not None else None
        for layer, kind in LAYERS.items():
            ds = informative([d for d in decisions if d.kind == kind])
            if not ds:
                continue
            s = self.students[layer]
            x = self.inputs.build(kind, ds, s.inputs, expert)
            with torch.no_grad():
                logits = self._nets[layer](torch.as_tensor((x - s.mean) / s.scale, dtype=torch.float32)).numpy()
            chosen = masked_argmax(logits, np.stack([_padded_mask(d) for d in ds]))
            answers.update({d.handle: int(a) for d, a in zip(ds, chosen.tolist())})
        return answers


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
