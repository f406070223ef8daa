"""Expert-labelled trajectories: collect them (expert or DAgger mixture driving), store them, load them.

One episode is one *shard*, an ``.npz`` file that loads with ``allow_pickle=False``. For every recorded
layer (``dispatch``: MADS decisions of off-map trains; ``routing``: MAPF decisions of on-map trains) a
shard holds one row per decision, keys prefixed by the layer:

=========================== ========================= =====================================================
key                         dtype, shape              meaning
=========================== ========================= =====================================================
``L__obs``                  float32 ``[n, 3, 53]``    routing: the MAPF observation the student sees
``L__obs__K``               per MADS key              dispatch: the MADS dict, one array per key ``K``
``L__mask``                 bool ``[n, A]``           allowed actions (A = 2 dispatch, 3 routing)
``L__expert_action``        int64 ``[n]``             the expert's answer (the label)
``L__action``               int64 ``[n]``             the answer carried out (expert or student)
``L__handle``               int64 ``[n]``             train id
``L__timestep``             int64 ``[n]``             simulator timestep of the decision
``L__arrived``              bool ``[n]``              the train reached its target by the episode's end
=========================== ========================= =====================================================

The ``timestep`` layer (the joint student's, :class:`~sb3_flatland.envs.timestep.TimestepView`) is recorded alone
and holds one row per simulator timestep with a decision, ``S`` = the level's trains:

=========================== ========================= =====================================================
``timestep__obs__K``        per graph key ``K``       the conflict graph (``nodes`` ``[n, S, F]``, ...)
``timestep__mask``          bool ``[n, S, 3]``        allowed actions per train slot (only 0 without a decision)
``timestep__pending``       bool ``[n, S]``           the train has a decision at this timestep
``timestep__kind``          int64 ``[n, S]``          its kind (0 dispatch, 1 routing; 2 none)
``timestep__expert_action`` int64 ``[n, S]``          the expert's answers (0 where no decision)
``timestep__action``        int64 ``[n, S]``          the answers carried out
``timestep__timestep``      int64 ``[n]``             simulator timestep
``timestep__arrived``       bool ``[n, S]``           the train reached its target by the episode's end
=========================== ========================= =====================================================

and ``meta``, a 0-d string array holding JSON: format version, level, seed, decision set, expert, the drivers
of both layers, the expert share ``beta`` and the episode's metrics. Shards are written atomically
(temporary file, then rename), so an interrupted collection keeps every finished episode and a rerun
skips them.

DAgger (Ross et al. 2011): at a recorded decision the carried-out action is the expert's with probability
``beta`` and the student's otherwise, and the expert labels every visited decision, so the data covers the
states the student actually reaches. The expert follows any simulator state (``pp_decisions`` replans when
trains leave its plan).
"""

from __future__ import annotations

import json
import os
import time
import warnings
import zipfile
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Optional, Sequence

import gymnasium as gym
import numpy as np

from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.plan_beside import PlanBeside
from sb3_flatland.controllers.policy import PolicyController
from sb3_flatland.errors import Sb3FlatlandError, UnknownNameError
from sb3_flatland.levels import Level, LevelLike, get_level, make_env
from sb3_flatland.parallel import check_backend, init_worker, run_tasks
from sb3_flatland.registry import make_expert, resolve_partner
from sb3_flatland.sim.decisions import N_ACTIONS, DecisionKind
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.views import get_view
from sb3_flatland.sim.options import DEFAULT_OPTIONS, SimOptions

#: Version of the shard layout written (2: the ``timestep`` layer); shards of a version not in
#: :data:`READABLE_VERSIONS` are refused.
FORMAT_VERSION = 2
#: Versions read: version 1 shards are version 2 shards without the ``timestep`` layer.
READABLE_VERSIONS = (1, 2)
#: The two decision layers and their kinds.
LAYERS = {"dispatch": DecisionKind.DISPATCH, "routing": DecisionKind.ROUTING}
#: The joint student's layer: every decision of a timestep in one row (recorded alone).
TIMESTEP = "timestep"
#: Every recordable layer.
RECORDABLE = (*LAYERS, TIMESTEP)
#: A driver spec meaning "the expert answers this layer".
EXPERT = "expert"


class DatasetError(Sb3FlatlandError, ValueError):
    """A shard that is missing, corrupt, truncated, of another format version, or of another layer or decision set."""


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to collect.

    :param level: the level.
    :param seed: the level seed.
    :param expert: a labelling name (:func:`~sb3_flatland.registry.expert_names`) or an ``mcts(SIMS,DEPTH):SPEC``; it labels every recorded decision.
    :param record: the layers whose decisions are recorded (``"dispatch"``, ``"routing"``), or ``("timestep",)``
        alone: one conflict-graph row per timestep, with one ``"timestep"`` driver for both layers and no guard.
    :param drivers: per layer, who carries out its decisions: :data:`EXPERT`, a partner name (``greedy``...) or
        a trained model path. At a recorded layer driven by a model (the student), the expert's action is taken
        with probability ``beta`` instead (DAgger's mixture).
    :param beta: expert share at recorded decisions of a student-driven layer, in ``[0, 1]``.
    :param options: the simulator's options (:class:`~sb3_flatland.sim.options.SimOptions`: decision set, shield),
        stored in the shard's meta.
    :param rng_seed: seed of the mixture's coin flips.
    :param mapf_layout: layout of the recorded routing observations
        (:data:`~sb3_flatland.observations.mapf.MAPF_LAYOUTS`).
    :param dispatch_guard: every dispatch answer, whoever gives it, runs within the conflict-aware guard
        (:mod:`sb3_flatland.controllers.guarded`): recorded dispatch masks hold the guard, a masked expert Dispatch
        is labelled Wait.
    """

    level: Level
    seed: int
    expert: str = "pp_decisions"
    record: tuple = ("routing",)
    drivers: tuple = (("dispatch", EXPERT), ("routing", EXPERT))
    beta: float = 1.0
    options: SimOptions = DEFAULT_OPTIONS
    rng_seed: int = 0
    mapf_layout: str = "paper"
    dispatch_guard: bool = False

    @property
    def decision_set(self) -> str:
        """The options' decision set."""
        return self.options.decision_set

    @property
    def shard_name(self) -> str:
        return f"L{self.level.name}_s{self.seed}.npz"


def check_task(task: EpisodeTask, build: bool = True) -> None:
    """Fail early, in the parent process, on what a worker would trip over.

    :param build: also build the expert and the driver models (False where they are about to be built anyway).
    :raises UnknownNameError: for an unknown expert, layer or decision set.
    :raises ValueError: for a beta outside [0, 1].
    :raises PartnerModelError: for a driver model of the wrong view.
    """
    if not isinstance(task.options, SimOptions):
        raise TypeError(f"options must be a SimOptions, not {type(task.options).__name__}")
    from sb3_flatland.observations.mapf import MAPF_LAYOUTS

    if task.mapf_layout not in MAPF_LAYOUTS:
        raise UnknownNameError(f"unknown MAPF layout {task.mapf_layout!r}; known: {', '.join(MAPF_LAYOUTS)}")
    for layer in (*task.record, *(lay for lay, _ in task.drivers)):
        if layer not in RECORDABLE:
            raise UnknownNameError(f"unknown layer {layer!r}; known: {', '.join(RECORDABLE)}")
    joint = TIMESTEP in task.record or any(lay == TIMESTEP for lay, _ in task.drivers)
    if joint and (tuple(task.record) != (TIMESTEP,) or [lay for lay, _ in task.drivers] != [TIMESTEP]):
        raise ValueError(f"the {TIMESTEP} layer is recorded alone, with one driver for both layers "
                         f"(got record={task.record}, drivers={task.drivers})")
    if joint and task.dispatch_guard:
        raise ValueError(f"the {TIMESTEP} layer is recorded without the dispatch guard")
    if not 0.0 <= task.beta <= 1.0:
        raise ValueError(f"beta={task.beta} must lie in [0, 1]")
    if build:
        make_expert(task.expert)
        for layer, spec in task.drivers:
            if spec != EXPERT:
                _driver(spec, LAYERS.get(layer))


def _driver(spec: str, kind: Optional[DecisionKind]) -> Controller:
    """The controller of a layer's driver spec (``kind`` None: the timestep layer, a joint model for both)."""
    if kind is None:
        return PolicyController.load(spec, view=TIMESTEP)
    return resolve_partner(spec, kind)


class _Recorder:
    """The rows of one layer in one episode."""

    def __init__(self, layer: str, sim: Simulator, mapf_layout: str = "paper") -> None:
        self.layer = layer
        # A routing layout that reads the plan records it from a rescheduler beside the expert, as the router will.
        plan = PlanBeside.for_layout(mapf_layout) if get_view(layer).takes_mapf_layout else None
        self.builder = get_view(layer).observation(sim, mapf_layout=mapf_layout, plan=plan)
        self.obs: list = []
        self.cols: dict[str, list] = {k: [] for k in ("mask", "expert_action", "action", "handle", "timestep")}

    def add(self, obs, masks: np.ndarray, expert: np.ndarray, taken: np.ndarray, handles: np.ndarray, t: int) -> None:
        self.obs.append(obs)
        for key, value in (("mask", masks), ("expert_action", expert), ("action", taken), ("handle", handles)):
            self.cols[key].append(value)
        self.cols["timestep"].append(np.full(len(handles), t, dtype=np.int64))

    def arrays(self, arrived: np.ndarray) -> dict[str, np.ndarray]:
        p = f"{self.layer}__"
        n_actions = N_ACTIONS[LAYERS[self.layer]]
        out = {}
        if isinstance(self.builder.space, gym.spaces.Dict):
            for key, space in self.builder.space.spaces.items():
                parts = [o[key] for o in self.obs]
                out[f"{p}obs__{key}"] = np.concatenate(parts) if parts else np.zeros((0, *space.shape), dtype=space.dtype)
        else:
            shape = self.builder.space.shape
            out[f"{p}obs"] = np.concatenate(self.obs).astype(np.float32) if self.obs else np.zeros((0, *shape), np.float32)
        dtypes = {"mask": bool, "expert_action": np.int64, "action": np.int64, "handle": np.int64, "timestep": np.int64}
        for key, parts in self.cols.items():
            empty = np.zeros((0, n_actions) if key == "mask" else (0,), dtype=dtypes[key])
            out[p + key] = np.concatenate(parts).astype(dtypes[key]) if parts else empty
        out[p + "arrived"] = arrived[out[p + "handle"]]
        return out


def collect_episode(task: EpisodeTask) -> tuple[dict[str, np.ndarray], dict]:
    """Play one episode and return its shard arrays and meta (see the module docstring).

    The expert is asked at every recorded decision (its answer is the label) and answers every layer whose
    driver is :data:`EXPERT`; one expert instance serves both, so a planner keeps one plan.
    """
    from flatland.envs.step_utils.states import TrainState

    from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
    from sb3_flatland.controllers.guarded import guard_decisions
    from sb3_flatland.controllers.policy import PolicyController

    check_task(task, build=False)  # the expert and the drivers are built below
    if tuple(task.record) == (TIMESTEP,):
        return _collect_timestep_episode(task)
    rng = np.random.default_rng(task.rng_seed)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(make_env(task.level, task.seed), options=task.options)
        expert = make_expert(task.expert)
        expert.reset(sim)
        drivers: dict[DecisionKind, Optional[Controller]] = {}
        for layer, spec in task.drivers:
            drivers[LAYERS[layer]] = None if spec == EXPERT else _driver(spec, LAYERS[layer])
        for d in drivers.values():
            if d is not None:
                d.reset(sim)
        recorders = {LAYERS[layer]: _Recorder(layer, sim, task.mapf_layout) for layer in task.record}
        guard = ConflictAwareDispatcher() if task.dispatch_guard else None
        while not sim.done:
            pending = sim.pending
            answers: dict[int, int] = {}
            # Routing first, as HierarchicalController does: dispatchers may look at this timestep's moves.
            for kind in (DecisionKind.ROUTING, DecisionKind.DISPATCH):
                decisions = [d for d in pending if d.kind == kind]
                if not decisions:
                    continue
                guarded = guard is not None and kind == DecisionKind.DISPATCH
                if guarded:  # the rule's checks of this timestep serve the mask and the gate
                    hits = guard.map_hits(sim, [d.handle for d in decisions])
                    decisions = guard_decisions(sim, decisions, guard, hits)
                driver = drivers.get(kind)
                rec = recorders.get(kind)
                if rec is None:
                    chosen = (expert if driver is None else driver).act(sim, decisions)
                    if guarded:
                        chosen = guard.gate(sim, {d.handle: _allowed(chosen[d.handle], d.mask) for d in decisions}, hits)
                    answers.update(chosen)
                    continue
                handles = np.array([d.handle for d in decisions], dtype=np.int64)
                masks = np.stack([d.mask for d in decisions])
                obs = rec.builder.batch(decisions)
                labels = expert.act(sim, decisions)
                # Under the guard the expert's Dispatch may be masked: its label is then Wait, the answer it can give.
                expert_a = np.array([_allowed(labels[h], m) for h, m in zip(handles.tolist(), masks)], dtype=np.int64)
                taken = expert_a
                if driver is not None:
                    if isinstance(driver, PolicyController) and driver.mapf_layout == task.mapf_layout:
                        student = driver.predict(obs, masks)  # the observation just built, not a second one
                    else:
                        chosen = driver.act(sim, decisions)
                        student = np.array([chosen[h] for h in handles.tolist()], dtype=np.int64)
                    taken = np.where(rng.random(len(handles)) < task.beta, expert_a, student)
                if guarded:  # trains dispatched earlier in this timestep count as active
                    final = guard.gate(sim, dict(zip(handles.tolist(), taken.tolist())), hits)
                    taken = np.array([final[h] for h in handles.tolist()], dtype=np.int64)
                rec.add(obs, masks, expert_a, taken, handles, sim.elapsed_steps)
                answers.update(zip(handles.tolist(), taken.tolist()))
            sim.step(answers)
        metrics = sim.metrics()
    arrived = sim.train_states == int(TrainState.DONE)
    arrays: dict[str, np.ndarray] = {}
    for rec in recorders.values():
        arrays.update(rec.arrays(arrived))
    meta = {
        "format_version": FORMAT_VERSION, "level": task.level.name, "level_params": _level_params(task.level),
        "seed": int(task.seed), **task.options.as_dict(), "expert": task.expert, "record": list(task.record),
        "drivers": {layer: spec for layer, spec in task.drivers}, "beta": float(task.beta), "rng_seed": int(task.rng_seed),
        "mapf_layout": task.mapf_layout, "dispatch_guard": bool(task.dispatch_guard),
        "metrics": {k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in metrics.as_dict().items()},
        "wall_time_s": round(time.perf_counter() - start, 4),
    }
    return arrays, meta


def _collect_timestep_episode(task: EpisodeTask) -> tuple[dict[str, np.ndarray], dict]:
    """:func:`collect_episode` of the ``timestep`` layer: one row per timestep, the expert labelling every pending
    decision and the student (a timestep-view model) answering all of them in one pass, each replaced by the
    expert's with probability ``beta``."""
    from flatland.envs.step_utils.states import TrainState

    from sb3_flatland.observations.conflict_graph import ConflictGraph, slot_masks

    rng = np.random.default_rng(task.rng_seed)
    start = time.perf_counter()
    spec = dict(task.drivers)[TIMESTEP]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulator(make_env(task.level, task.seed), options=task.options)
        expert = make_expert(task.expert)
        expert.reset(sim)
        student = None if spec == EXPERT else _driver(spec, None)
        if student is not None:
            student.reset(sim)
        n = sim.n_trains
        graph = ConflictGraph(sim, n_slots=n, mapf_layout=task.mapf_layout)
        rows: dict[str, list] = {k: [] for k in ("mask", "pending", "kind", "expert_action", "action", "timestep")}
        obs: list[dict] = []
        while not sim.done:
            pending = sim.pending
            handles = np.array([d.handle for d in pending], dtype=np.int64)
            obs.append(graph.build(pending))
            labels = expert.act(sim, pending)
            expert_a = np.array([_allowed(labels[d.handle], d.mask) for d in pending], dtype=np.int64)
            taken = expert_a
            if student is not None:
                chosen = student.act(sim, pending)
                taken = np.where(rng.random(len(pending)) < task.beta, expert_a, [chosen[h] for h in handles.tolist()])
            full = {"expert_action": np.zeros(n, np.int64), "action": np.zeros(n, np.int64)}
            full["expert_action"][handles], full["action"][handles] = expert_a, taken
            kind = np.full(n, 2, dtype=np.int64)
            kind[handles] = [int(d.kind) for d in pending]
            for key, value in (("mask", slot_masks(pending, n)), ("pending", kind < 2), ("kind", kind),
                               ("expert_action", full["expert_action"]), ("action", full["action"]),
                               ("timestep", sim.elapsed_steps)):
                rows[key].append(value)
            sim.step(dict(zip(handles.tolist(), np.asarray(taken).tolist())))
        metrics = sim.metrics()
    arrived = sim.train_states == int(TrainState.DONE)
    p = f"{TIMESTEP}__"
    arrays = {f"{p}obs__{key}": np.stack([o[key] for o in obs]) if obs else np.zeros((0, *space.shape), space.dtype)
              for key, space in graph.space.spaces.items()}
    dtypes = {"mask": bool, "pending": bool, "kind": np.int64, "expert_action": np.int64, "action": np.int64, "timestep": np.int64}
    empty = {"mask": (0, n, 3), "timestep": (0,)}
    for key, parts in rows.items():
        arrays[p + key] = np.stack(parts).astype(dtypes[key]) if parts else np.zeros(empty.get(key, (0, n)), dtypes[key])
    arrays[p + "arrived"] = np.repeat(arrived[None], arrays[p + "mask"].shape[0], axis=0)
    meta = {
        "format_version": FORMAT_VERSION, "level": task.level.name, "level_params": _level_params(task.level),
        "seed": int(task.seed), **task.options.as_dict(), "expert": task.expert, "record": [TIMESTEP],
        "drivers": {TIMESTEP: spec}, "beta": float(task.beta), "rng_seed": int(task.rng_seed),
        "mapf_layout": task.mapf_layout, "dispatch_guard": False,
        "metrics": {k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in metrics.as_dict().items()},
        "wall_time_s": round(time.perf_counter() - start, 4),
    }
    return arrays, meta


def _allowed(action: int, mask: np.ndarray) -> int:
    """``action`` if ``mask`` allows it, else the first allowed action."""
    return int(action) if mask[int(action)] else int(np.flatnonzero(mask)[0])


def _level_params(level: Level) -> dict:
    return {k: (v if isinstance(v, (int, float, str, bool)) or v is None else str(v)) for k, v in asdict(level).items()}


def write_shard(path: Path | str, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Write one shard atomically (a partly written file is never left under ``path``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(tmp, path)
    return path


def read_shard(path: Path | str) -> tuple[dict[str, np.ndarray], dict]:
    """Arrays and meta of one shard, loaded without pickle.

    :raises DatasetError: for a missing, corrupt or truncated file, or one of another format version.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise DatasetError(f"dataset shard {str(path)!r} does not exist") from None
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError) as exc:
        raise DatasetError(f"dataset shard {str(path)!r} is corrupt or truncated ({type(exc).__name__}: {exc})") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (KeyError, json.JSONDecodeError):
        raise DatasetError(f"dataset shard {str(path)!r} has no readable meta record: not a shard of sb3_flatland") from None
    if meta.get("format_version") not in READABLE_VERSIONS:
        raise DatasetError(
            f"dataset shard {str(path)!r} has format version {meta.get('format_version')!r}; this version reads "
            f"{', '.join(map(str, READABLE_VERSIONS))}: collect it again"
        )
    return arrays, meta


@dataclass
class Dataset:
    """The decisions of one layer from many shards, concatenated.

    :ivar obs: float32 ``[n, 3, 53]`` (routing) or a dict of MADS arrays ``[n, ...]`` (dispatch).
    :ivar mask: bool ``[n, A]``.
    :ivar expert_action, action, handle, timestep, seed: int64 ``[n]``.
    :ivar level: str ``[n]``; ``arrived``: bool ``[n]``.
    :ivar episode: int64 ``[n]``, index of the sample's shard in ``shards`` (validation splits by episode).
    """

    layer: str
    decision_set: str
    obs: object
    mask: np.ndarray
    expert_action: np.ndarray
    action: np.ndarray
    handle: np.ndarray
    timestep: np.ndarray
    arrived: np.ndarray
    level: np.ndarray
    seed: np.ndarray
    episode: np.ndarray
    shards: list = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.mask.shape[0])

    def subset(self, index: np.ndarray) -> "Dataset":
        """The rows ``index`` (int or bool array)."""
        obs = {k: v[index] for k, v in self.obs.items()} if isinstance(self.obs, dict) else self.obs[index]
        cols = {k: getattr(self, k)[index] for k in ("mask", "expert_action", "action", "handle", "timestep", "arrived",
                                                       "level", "seed", "episode")}
        return Dataset(self.layer, self.decision_set, obs, shards=list(self.shards), **cols)


@dataclass
class TimestepDataset:
    """The timesteps of many ``timestep``-layer shards, padded to ``n_slots`` train slots.

    :ivar obs: dict of graph arrays ``[n, n_slots, ...]`` (:func:`~sb3_flatland.observations.conflict_graph.conflict_graph_space`).
    :ivar mask: bool ``[n, n_slots, 3]``; ``pending``: bool ``[n, n_slots]``; ``kind``, ``expert_action``, ``action``:
        int64 ``[n, n_slots]``; ``timestep``, ``seed``, ``episode``: int64 ``[n]``; ``level``: str ``[n]``.
    """

    decision_set: str
    obs: dict
    mask: np.ndarray
    pending: np.ndarray
    kind: np.ndarray
    expert_action: np.ndarray
    action: np.ndarray
    timestep: np.ndarray
    level: np.ndarray
    seed: np.ndarray
    episode: np.ndarray
    shards: list = field(default_factory=list)
    layer: str = TIMESTEP

    def __len__(self) -> int:
        return int(self.mask.shape[0])

    @property
    def n_slots(self) -> int:
        return int(self.mask.shape[1])

    def informative(self) -> np.ndarray:
        """bool ``[n, n_slots]``: pending decisions with more than one allowed action (the others teach nothing)."""
        return self.pending & (self.mask.sum(axis=2) > 1)


def _pad_slots(a: np.ndarray, n_slots: int, fill=0) -> np.ndarray:
    """``a`` ``[n, S, ...]`` padded with ``fill`` to ``[n, n_slots, ...]``."""
    pad = [(0, 0), (0, n_slots - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
    return np.pad(a, pad, constant_values=fill)


def load_timestep_dataset(paths: Iterable[Path | str], n_slots: int, options: Optional[SimOptions] = None,
                          mapf_layout: Optional[str] = None) -> TimestepDataset:
    """Load ``timestep``-layer shards, padding every level's slots to ``n_slots``; timesteps with no informative
    decision are dropped.

    :param options: if given, every shard must have been collected under these simulator options.
    :raises DatasetError: for a bad shard, one without the layer, a level with more trains than ``n_slots``, mixed
        simulator options or MAPF layouts, or no shard at all.
    """
    files = _shard_files(paths)
    parts, found, layouts = [], [], set()
    p = f"{TIMESTEP}__"
    for i, f in enumerate(files):
        arrays, meta = read_shard(f)
        if TIMESTEP not in meta.get("record", []):
            raise DatasetError(f"dataset shard {str(f)!r} holds no {TIMESTEP} rows (it records {meta.get('record')})")
        found.append(_shard_options(meta))
        layouts.add(meta.get("mapf_layout", "paper"))
        cols = {k[len(p):]: v for k, v in arrays.items() if k.startswith(p)}
        S = cols["mask"].shape[1]
        if S > n_slots:
            raise DatasetError(f"dataset shard {str(f)!r} has {S} trains, more than the model's {n_slots} slots")
        keep = (cols["pending"] & (cols["mask"].sum(axis=2) > 1)).any(axis=1)
        cols = {k: v[keep] for k, v in cols.items()}
        for k, v in list(cols.items()):
            if v.ndim >= 2:  # per-slot columns (the timestep of each row is 1-D)
                cols[k] = _pad_slots(v, n_slots, fill=2 if k == "kind" else 0)
        cols["mask"][:, S:, 0] = True  # padded slots allow the placeholder only
        n = cols["timestep"].shape[0]
        cols["level"] = np.full(n, meta["level"])
        cols["seed"] = np.full(n, meta["seed"], dtype=np.int64)
        cols["episode"] = np.full(n, i, dtype=np.int64)
        cols.pop("arrived", None)
        parts.append(cols)
    collected = _one_options(found, options)
    _check_one(layouts, mapf_layout, "MAPF layouts")
    merged = {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
    obs = {k[len("obs__"):]: merged.pop(k) for k in [k for k in merged if k.startswith("obs__")]}
    return TimestepDataset(collected.decision_set, obs, shards=[str(f) for f in files], **merged)


def _shard_files(paths: Iterable[Path | str]) -> list[Path]:
    paths = list(paths)
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        files.extend(sorted(p.glob("*.npz")) if p.is_dir() else [p])
    if not files:
        raise DatasetError(f"no dataset shards in {', '.join(map(str, paths)) or 'nothing'}")
    return files


def _shard_options(meta: dict) -> SimOptions:
    """The simulator options a shard was collected under (shards from before the shield was stored: none)."""
    return SimOptions(meta["decision_set"], bool(meta.get("shield", False)))


def _one_options(found: Sequence[SimOptions], wanted: Optional[SimOptions]) -> SimOptions:
    """The one set of options of a dataset's shards.

    :raises DatasetError: for shards of several decision sets, with and without the shield, or not ``wanted``.
    """
    _check_one({o.decision_set for o in found}, None if wanted is None else wanted.decision_set, "decision sets")
    _check_one({"shield" if o.shield else "no shield" for o in found},
               None if wanted is None else ("shield" if wanted.shield else "no shield"), "shield settings")
    return found[0]


def _check_one(found: set, wanted: Optional[str], what: str) -> None:
    if len(found) > 1 or (wanted is not None and found != {wanted}):
        want = f" (wanted {wanted!r})" if wanted is not None else ""
        raise DatasetError(f"the shards were collected under {what} {sorted(found)}{want}; use one per dataset")


def load_dataset(
    paths: Iterable[Path | str], layer: str, only_arrived: bool = False, options: Optional[SimOptions] = None,
    mapf_layout: Optional[str] = None,
) -> Dataset:
    """Load the ``layer`` decisions of shards (files, or folders whose ``*.npz`` are read).

    :param only_arrived: keep only decisions of trains that reached their target (the paper's filter).
    :param options: if given, every shard must have been collected under these simulator options.
    :param mapf_layout: if given (routing), every shard must hold observations of this MAPF layout.
    :raises DatasetError: for a bad shard, a shard without the layer, mixed simulator options, or no shard at all.
    """
    if layer == TIMESTEP:
        raise UnknownNameError(f"the {TIMESTEP} layer loads with load_timestep_dataset (it needs the model's slot count)")
    if layer not in LAYERS:
        raise UnknownNameError(f"unknown layer {layer!r}; known: {', '.join(LAYERS)}")
    files = _shard_files(paths)
    parts, found, layouts = [], [], set()
    prefix = f"{layer}__"
    for i, f in enumerate(files):
        arrays, meta = read_shard(f)
        if layer not in meta.get("record", []):
            raise DatasetError(f"dataset shard {str(f)!r} holds no {layer} decisions (it records {meta.get('record')})")
        found.append(_shard_options(meta))
        layouts.add(meta.get("mapf_layout", "paper") if get_view(layer).takes_mapf_layout else "-")
        cols = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
        n = cols["mask"].shape[0]
        cols["level"] = np.full(n, meta["level"])
        cols["seed"] = np.full(n, meta["seed"], dtype=np.int64)
        cols["episode"] = np.full(n, i, dtype=np.int64)
        parts.append(cols)
    collected = _one_options(found, options)
    if len(layouts) > 1 or (mapf_layout is not None and get_view(layer).takes_mapf_layout and layouts != {mapf_layout}):
        want = f" (wanted {mapf_layout!r})" if mapf_layout is not None else ""
        raise DatasetError(f"the shards hold MAPF observations of layouts {sorted(layouts)}{want}; use one layout per dataset")
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    obs_keys = [k for k in merged if k.startswith("obs__")]
    obs = {k[len("obs__"):]: merged.pop(k) for k in obs_keys} if obs_keys else merged.pop("obs")
    ds = Dataset(layer, collected.decision_set, obs, shards=[str(f) for f in files], **merged)
    return ds.subset(ds.arrived) if only_arrived else ds


def collect(
    tasks: Sequence[EpisodeTask], out_dir: Path | str, workers: int = 1, progress: bool = True,
    backend: str = "local", address: Optional[str] = None,
) -> dict:
    """Collect ``tasks`` into ``out_dir`` (one shard per episode); shards already there are kept and skipped.

    :param workers: parallel episodes (``local``: processes; ``ray``: the CPUs of a local Ray instance).
    :param backend: where the episodes run (:data:`~sb3_flatland.parallel.BACKENDS`): ``local`` processes or
        ``ray``; the shards are the same either way (but for their wall time).
    :param address: ``ray``: the cluster's ``HOST:PORT`` (None: a local Ray instance of ``workers`` CPUs).
    :return: ``{"episodes", "skipped", "decisions": {layer: n}, "wall_time_s"}`` of this call.
    :raises UnknownNameError, ValueError, PartnerModelError: for a bad task, before any episode runs.
    :raises BackendError: for an unknown backend, Ray not installed or a cluster that cannot be reached.
    """
    check_backend(backend, address)
    out_dir = Path(out_dir)
    built = set()
    for t in tasks:
        # Episodes of one run share their expert and drivers: build (and load) each combination once.
        check_task(t, build=(t.expert, t.drivers) not in built)
        built.add((t.expert, t.drivers))
    todo = [t for t in tasks if not (out_dir / t.shard_name).exists()]
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    counts: dict[str, int] = {}
    # Long episodes first keep the workers busy until the end.
    results = run_tasks(_collect_task, todo, workers, backend=backend, address=address, initializer=init_worker,
                        order=lambda t: -t.level.n_trains)
    for task, arrays, meta in _progress(results, len(todo), progress, len(tasks) - len(todo)):
        write_shard(out_dir / task.shard_name, arrays, meta)
        for layer in task.record:
            counts[layer] = counts.get(layer, 0) + int(arrays[f"{layer}__mask"].shape[0])
    return {"episodes": len(todo), "skipped": len(tasks) - len(todo), "decisions": counts,
            "wall_time_s": round(time.perf_counter() - start, 2)}


def _collect_task(task: EpisodeTask):
    arrays, meta = collect_episode(task)
    return task, arrays, meta


def _progress(it: Iterator, total: int, enabled: bool, skipped: int) -> Iterator:
    if not enabled:
        yield from it
        return
    from tqdm.auto import tqdm

    n = 0
    with tqdm(total=total, desc=f"collect ({skipped} already done)" if skipped else "collect", unit="ep") as bar:
        for item in it:
            n += sum(int(item[1][f"{layer}__mask"].shape[0]) for layer in item[0].record)
            bar.set_postfix_str(f"{n} decisions")
            bar.update(1)
            yield item


def episode_tasks(
    levels: Sequence[LevelLike], seeds: Sequence[int], **kwargs,
) -> list[EpisodeTask]:
    """One :class:`EpisodeTask` per (level, seed), the mixture's coin seeded by both."""
    out = []
    for lv in levels:
        level = get_level(lv)
        for s in seeds:
            out.append(EpisodeTask(level=level, seed=int(s), rng_seed=zlib.crc32(f"{level.name}/{s}".encode()), **kwargs))
    return out
