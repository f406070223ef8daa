"""How well a student imitates its expert: label accuracy on the expert's states and agreement on its own.

A *student* is the best models of an imitation run folder (``scripts/train_bc.py``): ``dispatch.zip`` +
``routing.zip`` (the per-train networks) or ``timestep.zip`` (the joint network). Both measures count only
decisions with more than one allowed action:

- *label accuracy*: the student's deterministic answer against the expert's label, in episodes the expert drives
  (the expert's own states, as behavioural cloning sees them);
- *agreement*: the same in episodes the student drives (expert share 0), the states DAgger is about.

Each is reported per layer (dispatch, routing) and over both.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.levels import LevelLike, get_level
from sb3_flatland.training.trajectories import LAYERS, TIMESTEP


class ProbeError(Sb3FlatlandError, ValueError):
    """A run folder without the models of a student."""


@dataclass(frozen=True)
class Student:
    """The models of one imitation run: ``layers`` maps ``dispatch``/``routing``/``timestep`` to a model path."""

    name: str
    run_dir: Path
    layers: dict

    @property
    def joint(self) -> bool:
        return TIMESTEP in self.layers

    @classmethod
    def from_run(cls, name: str, run_dir: Path | str) -> "Student":
        """:raises ProbeError: if the folder holds neither ``timestep.zip`` nor ``dispatch.zip`` and ``routing.zip``."""
        run_dir = Path(run_dir)
        if (run_dir / "timestep.zip").is_file():
            return cls(name, run_dir, {"timestep": run_dir / "timestep.zip"})
        if (run_dir / "dispatch.zip").is_file() and (run_dir / "routing.zip").is_file():
            return cls(name, run_dir, {"dispatch": run_dir / "dispatch.zip", "routing": run_dir / "routing.zip"})
        raise ProbeError(f"{str(run_dir)!r} holds no student (timestep.zip, or dispatch.zip and routing.zip)")


    def probe_key(self, expert: str, levels: Sequence[LevelLike], seeds: Sequence[int]) -> str:
        """A digest of what a probe of this student measures: its models' bytes, the expert, levels and seeds."""
        digest = hashlib.sha1(repr((expert, [get_level(lv) for lv in levels], [int(s) for s in seeds])).encode())
        for layer in sorted(self.layers):
            digest.update(layer.encode() + Path(self.layers[layer]).read_bytes())
        return digest.hexdigest()


def probe_work(folder: Path, key: str) -> Path:
    """``folder``, emptied unless it holds the episodes of ``key`` (:meth:`Student.probe_key`): a resumed run's new
    best models, other levels or seeds are measured afresh; the same ones reuse what was collected."""
    stamp = folder / "probe_key.txt"
    if folder.exists() and (not stamp.is_file() or stamp.read_text().strip() != key):
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stamp.write_text(key + "\n")
    return folder


def probe_tasks(student: Student, expert: str, levels: Sequence[LevelLike], seeds: Sequence[int], driven_by: str,
                mapf_layout: str = "look_through"):
    """The episodes to collect: ``driven_by`` ``"expert"`` (label accuracy) or ``"student"`` (agreement)."""
    from sb3_flatland.training.trajectories import EXPERT, episode_tasks

    if driven_by not in ("expert", "student"):
        raise ProbeError(f"driven_by must be 'expert' or 'student', not {driven_by!r}")
    spec = (lambda layer: EXPERT) if driven_by == "expert" else (lambda layer: str(student.layers[layer]))
    if student.joint:
        record, drivers = (TIMESTEP,), ((TIMESTEP, spec(TIMESTEP)),)
    else:
        record, drivers = tuple(LAYERS), tuple((layer, spec(layer)) for layer in LAYERS)
    return episode_tasks([get_level(lv) for lv in levels], list(seeds), expert=expert, record=record, drivers=drivers,
                         beta=1.0 if driven_by == "expert" else 0.0, mapf_layout=mapf_layout)


def _decisions(student: Student, shards: Path, n_slots: int = 0) -> dict[str, tuple]:
    """Per-train student: per layer, (observations, masks, expert labels, carried-out answers) of the informative
    decisions. Joint student: ``{"timestep": (dataset, informative)}``, the :class:`TimestepDataset` and its bool
    ``[rows, slots]`` of informative pending decisions."""
    from sb3_flatland.training.bc import informative
    from sb3_flatland.training.trajectories import load_dataset, load_timestep_dataset

    if not student.joint:
        out = {}
        for layer in LAYERS:
            ds = load_dataset([shards], layer)
            ds = ds.subset(np.flatnonzero(informative(ds)))
            out[layer] = (ds.obs, ds.mask, ds.expert_action, ds.action)
        return out
    ds = load_timestep_dataset([shards], n_slots=n_slots)
    return {"timestep": (ds, ds.informative())}


def accuracy(student: Student, shards: Path, predict: bool) -> dict[str, float]:
    """Share of informative decisions where the student's answer is the expert's label, per layer and ``all``.

    :param predict: ask the student's models (label accuracy on shards the expert drove); False: read the answers
        carried out (agreement on shards the student drove).
    """
    import torch

    from sb3_flatland.controllers.policy import PolicyController

    hits: dict[str, list] = {"dispatch": [], "routing": []}
    if student.joint:
        policy = PolicyController.load(student.layers["timestep"]).model.policy
        ds, info = _decisions(student, shards, n_slots=int(policy.observation_space["nodes"].shape[0]))["timestep"]
        if predict:
            answers = []
            with torch.no_grad():
                for lo in range(0, len(ds), 256):
                    obs, _ = policy.obs_to_tensor({k: v[lo: lo + 256] for k, v in ds.obs.items()})
                    logits = policy.slot_logits(obs).cpu().numpy()
                    answers.append(np.argmax(np.where(ds.mask[lo: lo + 256], logits, -np.inf), axis=2))
            answer = np.concatenate(answers) if answers else np.zeros_like(ds.action)
        else:
            answer = ds.action
        for layer, kind in (("dispatch", 0), ("routing", 1)):
            sel = info & (ds.kind == kind)
            hits[layer] = (answer[sel] == ds.expert_action[sel]).tolist()
    else:
        for layer, (obs, mask, label, taken) in _decisions(student, shards).items():
            answer = PolicyController.load(student.layers[layer], view=layer).predict(obs, mask) if predict and len(label) else taken
            hits[layer] = (np.asarray(answer) == label).tolist()
    out = {layer: float(np.mean(h)) if h else float("nan") for layer, h in hits.items()}
    both = hits["dispatch"] + hits["routing"]
    out["all"] = float(np.mean(both)) if both else float("nan")
    out["n"] = len(both)
    return out


def rollout(run_dir: Path, iteration: Optional[int] = None) -> dict[str, float]:
    """Mean success, deadlock and cancelled rates (overall and per level) of the run's validation episodes of
    ``iteration`` (default: the best one, whose models the run keeps)."""
    import csv

    run_dir = Path(run_dir)
    if iteration is None:
        text = (run_dir / "best_iteration.txt").read_text().split()[0]
        iteration = int(text)
    path = run_dir / ("init_validation.csv" if iteration < 0 else f"iter_{iteration}/validation.csv")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    out: dict[str, float] = {"iteration": iteration}
    for key in ("success_rate", "deadlock_rate", "cancelled_rate"):
        out[key] = float(np.mean([float(r[key]) for r in rows]))
    for level in sorted({r["level"] for r in rows}):
        out[f"success_L{level}"] = float(np.mean([float(r["success_rate"]) for r in rows if r["level"] == level]))
    return out
