"""The imitation loop: iterations of collect (DAgger mixture) -> behavioural cloning -> validation.

A run folder (``logs/bc/{view}_{N}/``) holds ``config.yml``, ``command.txt``, one ``iter_K/`` per iteration
(``data/`` shards, ``LAYER.zip`` models, ``bc_LAYER.csv`` epoch histories, ``validation.csv`` records),
``curve.csv`` / ``curve.md`` / ``curve.png`` (validation success per iteration, with the budget spent) and
``LAYER.zip``, the best iteration's models by mean validation success. Every step of an iteration is
resumable (shards already collected are skipped, a cloned model already saved is kept, validation records
are appended per episode); an iteration counts as finished once its row is in ``curve.csv``.

Iteration ``K`` (from 0) collects ``episodes_per_level`` episodes of every training level with the current
students driving the learned layers (none before the first clone: the expert drives, which is plain BC),
each recorded decision carried out by the expert with probability ``beta[K]`` and labelled by the expert
always. The students are then cloned, warm-started from the previous iteration, on the aggregate of all
iterations' data (DAgger's aggregation).
"""

from __future__ import annotations

import csv
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from sb3_flatland.errors import InvalidLevelError, Sb3FlatlandError
from sb3_flatland.levels import Level, get_level, validation_seeds
from sb3_flatland.registry import expert_names, partner_names
from sb3_flatland.reporting import git_revision
from sb3_flatland.sim.decision_sets import DEFAULT_DECISION_SET
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.specs import GUARD_PREFIX, is_search_spec
from sb3_flatland.training.bc import BCConfig, behaviour_clone, new_model, save_model
from sb3_flatland.training.curves import iteration_label, write_iteration_curve
from sb3_flatland.training.trajectories import (EXPERT, LAYERS, TIMESTEP, collect, episode_tasks, load_dataset,
                                                load_timestep_dataset)

#: Default networks per layer: MAPF an MLP over the flattened [3, 53] observation, MADS the MADS extractor.
DEFAULT_NETWORKS = {
    "routing": {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": [256, 256]}},
    "dispatch": {"policy": "MultiInputPolicy", "policy_kwargs": {
        "features_extractor": "mads", "features_extractor_kwargs": {"embed_dim": 64, "net_arch": [128, 64], "activation": "tanh"},
        "net_arch": [64]}},
    # The joint student (both layers, one pass per timestep); n_slots: train slots of the model (>= every level's trains).
    TIMESTEP: {"policy": "JointPolicy", "policy_kwargs": {"embed_dim": 64, "n_heads": 4, "n_rounds": 2, "use_edges": True,
                                                          "n_slots": 80}},
}
SECTION_KEYS = {"expert", "decision_set", "shield", "mapf_layout", "dispatch_guard", "learn", "drivers", "init", "levels", "episodes_per_level", "iterations", "beta",
                "only_arrived", "seed_start", "networks", "bc", "validation", "until"}
#: In an MCTS expert spec, ``mcts(SIMS,DEPTH[,CONFIDENT]):student`` stands for the current students (with the
#: configured drivers): the paper's loop, where the policy being trained is the search's prior and roll-out policy.
STUDENT = "student"
#: The stand-in student of a layer before its first clone (no trained policy yet): uniform priors, and the
#: layer's heuristic in the roll-outs.
BOOTSTRAP_STUDENT = {"dispatch": "conflict_aware", "routing": "greedy"}


def level_from_config(entry) -> Level:
    """A level of a config: a paper level id (0-4) or a mapping of :class:`~sb3_flatland.levels.Level` fields
    (``{n_trains: 15, width: 30, height: 30, n_cities: 3, malfunction_interval: 0}``; ``name`` defaults to
    ``{n_trains}t_{width}x{height}_{n_cities}c``).

    :raises InvalidLevelError: for a bad field value; :class:`UnknownNameError` for an unknown id.
    """
    if isinstance(entry, dict):
        fields = dict(entry)
        if "malfunction_duration" in fields:
            fields["malfunction_duration"] = tuple(fields["malfunction_duration"])
        fields.setdefault("name", f"{fields.get('n_trains')}t_{fields.get('width')}x{fields.get('height')}_{fields.get('n_cities')}c")
        try:
            return Level(**fields)
        except TypeError as exc:
            raise InvalidLevelError(f"level {entry}: {exc}") from None
    return get_level(entry)


class DaggerConfigError(Sb3FlatlandError, ValueError):
    """A section of ``zoo_configs/bc.yml`` that cannot be run."""


@dataclass
class DaggerConfig:
    """One section of ``zoo_configs/bc.yml`` (see that file for the meaning of each key)."""

    learn: list
    expert: str = "pp_decisions"
    decision_set: str = DEFAULT_DECISION_SET
    shield: bool = False
    mapf_layout: str = "paper"
    dispatch_guard: bool = False
    drivers: dict = field(default_factory=dict)
    init: dict = field(default_factory=dict)
    levels: list = field(default_factory=lambda: [0, 1, 2])
    episodes_per_level: int = 10
    iterations: int = 3
    beta: list = field(default_factory=lambda: [1.0, 0.5, 0.25])
    only_arrived: bool = False
    seed_start: int = 10_000
    networks: dict = field(default_factory=dict)
    bc: BCConfig = field(default_factory=BCConfig)
    validation: dict = field(default_factory=lambda: {"levels": [0, 1, 2], "seeds": 10})
    until: Optional[float] = None

    @classmethod
    def from_section(cls, section: dict, name: str = "section") -> "DaggerConfig":
        """:raises DaggerConfigError: for an unknown key, layer, expert, level or a bad value (names the key)."""
        unknown = sorted(set(section) - SECTION_KEYS)
        if unknown:
            raise DaggerConfigError(f"[{name}]: unknown key(s) {', '.join(map(repr, unknown))}; known: {', '.join(sorted(SECTION_KEYS))}")
        s = dict(section)
        try:
            s["bc"] = BCConfig.from_dict(s.get("bc"))
        except Sb3FlatlandError as exc:
            raise DaggerConfigError(f"[{name}]: {exc}") from None
        if "learn" not in s:
            raise DaggerConfigError(f"[{name}]: 'learn' (the layers to train: dispatch, routing) is missing")
        try:
            s["levels"] = [level_from_config(lv) for lv in s.get("levels", [0, 1, 2])]
            if isinstance(s.get("validation"), dict) and "levels" in s["validation"]:
                s["validation"] = {**s["validation"], "levels": [level_from_config(lv) for lv in s["validation"]["levels"]]}
        except Sb3FlatlandError as exc:
            raise DaggerConfigError(f"[{name}]: {exc}") from None
        cfg = cls(**s)
        cfg._check(name)
        return cfg

    @property
    def joint(self) -> bool:
        """Whether the stage trains the joint student (``learn: [timestep]``): both layers, one pass per timestep."""
        return list(self.learn) == [TIMESTEP]

    def _check(self, name: str) -> None:
        if TIMESTEP in self.learn or TIMESTEP in self.init:
            if not self.joint or self.drivers or set(self.init) - {TIMESTEP}:
                raise DaggerConfigError(f"[{name}]: the {TIMESTEP} layer is learned alone and decides both layers: no "
                                        f"driver, no other layer (got learn={self.learn}, drivers={list(self.drivers)})")
            if self.dispatch_guard or self.validation.get("dispatch_guard"):
                raise DaggerConfigError(f"[{name}]: the joint student runs without the dispatch guard")
            if self.only_arrived:
                raise DaggerConfigError(f"[{name}]: only_arrived filters decisions, and the joint student learns whole "
                                        "timesteps: leave it false")
            if self.searches_student:
                raise DaggerConfigError(f"[{name}]: the joint student has no search expert over itself (got expert="
                                        f"{self.expert!r}); label it with a planner expert")
            self._check_common(name)
            return
        bad = [x for x in self.learn if x not in LAYERS] + [x for x in {**self.drivers, **self.init} if x not in LAYERS]
        if bad or not self.learn:
            raise DaggerConfigError(f"[{name}]: layers must be among {', '.join(LAYERS)} (got learn={self.learn}, "
                                    f"drivers={list(self.drivers)}, init={list(self.init)})")
        if set(self.learn) & set(self.drivers):
            raise DaggerConfigError(f"[{name}]: layer(s) {sorted(set(self.learn) & set(self.drivers))} are learned, "
                                    "they take no driver")
        missing = [layer for layer in LAYERS if layer not in self.learn and layer not in self.drivers]
        if missing:
            raise DaggerConfigError(f"[{name}]: layer(s) {missing} are neither learned nor given a driver "
                                    f"(expert, a partner name or a model path)")
        self._check_common(name)

    def _check_common(self, name: str) -> None:
        from sb3_flatland.observations.mapf import MAPF_LAYOUTS

        if self.mapf_layout not in MAPF_LAYOUTS:
            raise DaggerConfigError(f"[{name}]: unknown mapf_layout {self.mapf_layout!r}; known: {', '.join(MAPF_LAYOUTS)}")
        if self.expert not in expert_names() and not is_search_spec(self.expert):
            raise DaggerConfigError(f"[{name}]: unknown expert {self.expert!r}; known: {', '.join(expert_names())}, "
                                    f"or mcts(SIMS,DEPTH[,CONFIDENT]):CONTROLLER (CONTROLLER {STUDENT}: the current students)")
        if self.searches_student and any(spec == EXPERT for spec in self.drivers.values()):
            raise DaggerConfigError(f"[{name}]: with the expert {self.expert!r} every non-learned layer needs a driver of "
                                    "its own (the search's roll-outs cannot use the search)")
        if self.until is not None and not 0.0 <= float(self.until) < 1.0:
            raise DaggerConfigError(f"[{name}]: until={self.until} must be a success rate in [0, 1)")
        try:
            self.options
            for lv in list(self.levels) + list(self.validation.get("levels", [])):
                get_level(lv)
        except (Sb3FlatlandError, TypeError) as exc:
            raise DaggerConfigError(f"[{name}]: {exc}") from None
        for key in ("episodes_per_level", "iterations"):
            if int(getattr(self, key)) < 1:
                raise DaggerConfigError(f"[{name}]: {key}={getattr(self, key)} must be >= 1")
        if not self.beta or any(not 0.0 <= float(b) <= 1.0 for b in self.beta):
            raise DaggerConfigError(f"[{name}]: beta={self.beta} must be a non-empty list of expert shares in [0, 1]")
        unknown = sorted(set(self.validation) - {"levels", "seeds", "dispatch_guard"})
        if unknown:
            raise DaggerConfigError(f"[{name}]: unknown validation key(s) {unknown}; known: levels, seeds, dispatch_guard")
        if int(self.validation.get("seeds", 0)) < 1 or not self.validation.get("levels"):
            raise DaggerConfigError(f"[{name}]: validation needs levels and seeds >= 1 (got {self.validation})")
        for layer, path in self.init.items():
            if not Path(path).is_file():
                raise DaggerConfigError(f"[{name}]: init model {path!r} of the {layer} layer does not exist")

    @property
    def validation_guard(self) -> bool:
        """Whether the validation (and so the shipped controller) runs the dispatcher within the conflict-aware
        guard: ``validation.dispatch_guard``, by default the collection's ``dispatch_guard``."""
        return bool(self.validation.get("dispatch_guard", self.dispatch_guard))

    @property
    def searches_student(self) -> bool:
        """Whether the expert is MCTS over the current students (``mcts(...):student``)."""
        return self.expert.startswith("mcts") and self.expert.rsplit(":", 1)[-1] == STUDENT

    def expert_at(self, students: dict) -> str:
        """The expert spec of an iteration whose students are ``students`` (layer -> model path): the config's
        expert, with ``student`` replaced by the students and drivers (:data:`BOOTSTRAP_STUDENT` before a
        layer's first clone)."""
        if not self.searches_student:
            return self.expert
        models = {layer: students.get(layer, BOOTSTRAP_STUDENT[layer]) for layer in self.learn}
        return self.expert[: -len(STUDENT)] + controller_spec(self, models)

    def beta_at(self, iteration: int) -> float:
        """The expert share of iteration ``iteration`` (0-based; the last value repeats)."""
        return float(self.beta[min(iteration, len(self.beta) - 1)])

    def network(self, layer: str) -> dict:
        net = {**DEFAULT_NETWORKS[layer], **(self.networks.get(layer) or {})}
        if layer == TIMESTEP:  # the configured policy_kwargs complete the default ones
            net["policy_kwargs"] = {**DEFAULT_NETWORKS[layer]["policy_kwargs"], **(net.get("policy_kwargs") or {})}
        return net

    @property
    def options(self) -> SimOptions:
        """The simulator's options of collection and validation (``decision_set``, ``shield``)."""
        return SimOptions(self.decision_set, self.shield)

    @property
    def n_slots(self) -> int:
        """Train slots of the joint student's model."""
        return int(self.network(TIMESTEP)["policy_kwargs"]["n_slots"])

    def driver_spec(self, layer: str) -> str:
        """The partner spec of a non-learned layer as the evaluator names it (the expert by its own name)."""
        spec = str(self.drivers[layer])
        if spec != EXPERT:
            return spec
        if self.expert not in partner_names(LAYERS[layer]):
            raise DaggerConfigError(f"expert {self.expert!r} cannot drive the {layer} layer in an evaluation; name a driver")
        return self.expert


CURVE_FIELDS = ["iteration", "beta", "episodes", "decisions_new", "decisions_total", "bc_epochs", "collect_s", "bc_s",
                "validate_s", "val_success", "val_deadlock", "git_rev"]


def read_curve(run_dir: Path) -> list[dict]:
    path = Path(run_dir) / "curve.csv"
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def run_dagger(run_dir: Path | str, cfg: DaggerConfig, workers: int = 1, progress: bool = True,
               log: Callable[[str], None] = print, backend: str = "local", address: Optional[str] = None) -> list[dict]:
    """Run (or resume) every iteration of ``cfg`` in ``run_dir``; return the curve rows.

    :param backend: where collection and validation episodes run (:data:`~sb3_flatland.parallel.BACKENDS`);
        cloning runs in this process either way.
    :param address: ``ray``: the cluster's ``HOST:PORT`` (None: a local Ray instance of ``workers`` CPUs).
    """
    run_dir = Path(run_dir)
    rows = read_curve(run_dir)
    levels = sorted({lv for lv in cfg.validation["levels"]}, key=str)
    extra_fields = [f"val_success_L{get_level(lv).name}" for lv in levels]
    start_row = rows[0] if rows and int(rows[0]["iteration"]) < 0 else None
    if start_row is None and cfg.learn and all(layer in cfg.init for layer in cfg.learn):
        # Starting from trained models: validate them first (iteration -1), so an iteration that does not beat
        # the starting point is never kept as the best.
        log("validating the starting models")
        t0 = time.perf_counter()
        val = validate(cfg, {layer: cfg.init[layer] for layer in cfg.learn}, run_dir / "init_validation.csv", workers, progress,
                       backend=backend, address=address)
        start_row = {"iteration": -1, "beta": "", "episodes": 0, "decisions_new": 0, "decisions_total": 0, "bc_epochs": 0,
                     "collect_s": 0.0, "bc_s": 0.0, "validate_s": round(time.perf_counter() - t0, 1),
                     "git_rev": git_revision(), **val}
        rows = [start_row] + rows
        _write_curve(run_dir, rows, extra_fields)
    offset = 1 if start_row is not None else 0
    for k in range(len(rows) - offset, cfg.iterations):
        if reached(cfg, rows):
            break
        it_dir = run_dir / f"iter_{k}"
        beta = cfg.beta_at(k)
        students = _students(run_dir, cfg, k)
        if cfg.joint:
            drivers = ((TIMESTEP, students.get(TIMESTEP, EXPERT)),)
        else:
            drivers = tuple((layer, students.get(layer, EXPERT) if layer in cfg.learn else str(cfg.drivers[layer]))
                            for layer in LAYERS)
        tasks = episode_tasks(cfg.levels, range(cfg.seed_start + 1000 * k, cfg.seed_start + 1000 * k + cfg.episodes_per_level),
                              expert=cfg.expert_at(students), record=tuple(cfg.learn), drivers=drivers, beta=beta, options=cfg.options,
                              mapf_layout=cfg.mapf_layout, dispatch_guard=bool(cfg.dispatch_guard))
        log(f"iteration {k}: collecting {len(tasks)} episodes (expert share {beta:g}, drivers {dict(drivers)})")
        t0 = time.perf_counter()
        summary = collect(tasks, it_dir / "data", workers=workers, progress=progress, backend=backend, address=address)
        collect_s = time.perf_counter() - t0
        decisions_new, decisions_total, epochs, bc_s = 0, 0, 0, 0.0
        for layer in cfg.learn:
            shards = [run_dir / f"iter_{j}" / "data" for j in range(k + 1)]
            if layer == TIMESTEP:
                data = load_timestep_dataset(shards, cfg.n_slots, options=cfg.options, mapf_layout=cfg.mapf_layout)
            else:
                data = load_dataset(shards, layer, only_arrived=cfg.only_arrived, options=cfg.options,
                                    mapf_layout=cfg.mapf_layout)
            this_iter = np.array([Path(f).parent == it_dir / "data" for f in data.shards])
            decisions_new += int(this_iter[data.episode].sum())
            decisions_total += len(data)
            target = it_dir / f"{layer}.zip"
            if target.exists():
                continue
            model = _model_to_train(cfg, layer, students.get(layer))
            if LAYERS[layer] == DecisionKind.DISPATCH:
                from sb3_flatland.controllers.guarded import DISPATCH_GUARD_ATTR

                setattr(model, DISPATCH_GUARD_ATTR, cfg.validation_guard)  # it runs as it is validated
            log(f"iteration {k}: cloning the {layer} layer on {len(data)} decisions")
            result = behaviour_clone(model, data, cfg.bc, progress=progress)
            _write_history(it_dir / f"bc_{layer}.csv", result)
            save_model(model, target)
            epochs += len(result.history)
            bc_s += result.wall_time_s
        t0 = time.perf_counter()
        val = validate(cfg, {layer: it_dir / f"{layer}.zip" for layer in cfg.learn}, it_dir / "validation.csv", workers, progress,
                       backend=backend, address=address)
        row = {"iteration": k, "beta": beta, "episodes": len(tasks), "decisions_new": decisions_new,
               "decisions_total": decisions_total, "bc_epochs": epochs, "collect_s": round(collect_s, 1), "bc_s": round(bc_s, 1),
               "validate_s": round(time.perf_counter() - t0, 1), "git_rev": git_revision(), **val}
        rows.append(row)
        _write_curve(run_dir, rows, extra_fields)
        log(f"iteration {k}: validation success {row['val_success']:.3f}, deadlocks {row['val_deadlock']:.3f} "
            f"({summary['decisions']} new decisions)")
        _keep_best(run_dir, cfg, rows)
    _write_curve(run_dir, rows, extra_fields)
    return rows


def reached(cfg: DaggerConfig, rows: list[dict]) -> bool:
    """Whether an iteration (not the starting models) validated above ``cfg.until``: the stage is finished."""
    return cfg.until is not None and any(int(r["iteration"]) >= 0 and float(r["val_success"]) > float(cfg.until) for r in rows)


def _students(run_dir: Path, cfg: DaggerConfig, k: int) -> dict:
    """The model path of each learned layer that drives iteration ``k`` (the previous iteration's clone, else init)."""
    out = {}
    for layer in cfg.learn:
        prev = run_dir / f"iter_{k - 1}" / f"{layer}.zip"
        if k > 0 and prev.exists():
            out[layer] = str(prev)
        elif layer in cfg.init:
            out[layer] = str(cfg.init[layer])
    return out


def _model_to_train(cfg: DaggerConfig, layer: str, start: Optional[str]):
    from sb3_contrib import MaskablePPO

    from sb3_flatland.training.sb3 import check_checkpoint_decision_set, tag_decision_set

    if start is None:
        net = cfg.network(layer)
        return new_model(layer, net["policy"], net.get("policy_kwargs"), decision_set=cfg.decision_set, seed=cfg.bc.seed,
                         mapf_layout=cfg.mapf_layout)
    check_checkpoint_decision_set(start, cfg.decision_set)
    model = MaskablePPO.load(start, device="cpu")
    tag_decision_set(model, cfg.decision_set)
    return model


def validate(cfg: DaggerConfig, models: dict, out_csv: Path, workers: int = 1, progress: bool = True,
             backend: str = "local", address: Optional[str] = None) -> dict:
    """Mean success and deadlock rates of the students (with the configured drivers) on the validation seeds,
    overall and per level (``val_success_L{level}``).

    :param backend, address: where the episodes run (see :func:`~sb3_flatland.evaluation.evaluate`).
    """
    from sb3_flatland.evaluation import evaluate

    spec = controller_spec(cfg, models)
    seeds = validation_seeds(cfg.validation["seeds"])
    rows = evaluate([spec], cfg.validation["levels"], seeds, out_csv, workers=workers, progress=progress,
                    options=cfg.options, backend=backend, address=address)
    out = {"val_success": float(np.mean([r["success_rate"] for r in rows])),
           "val_deadlock": float(np.mean([r["deadlock_rate"] for r in rows]))}
    for lv in cfg.validation["levels"]:
        name = get_level(lv).name
        out[f"val_success_L{name}"] = float(np.mean([r["success_rate"] for r in rows if str(r["level"]) == name]))
    return out


def controller_spec(cfg: DaggerConfig, models: dict) -> str:
    """``DISPATCHER+ROUTER`` of the students ``models`` (layer -> path) and the configured drivers; the joint
    student's model path alone."""
    if cfg.joint:
        return str(models.get(TIMESTEP, cfg.expert))
    parts = [str(models[layer]) if layer in models else cfg.driver_spec(layer) for layer in LAYERS]
    if cfg.validation_guard:
        parts[0] = GUARD_PREFIX + parts[0]
    return "+".join(parts)


def _write_history(path: Path, result) -> None:
    keys = list(result.history[0]) if result.history else ["epoch"]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys + ["best_epoch", "stopped_early", "n_train", "n_val", "wall_time_s"])
        w.writeheader()
        for h in result.history:
            w.writerow({**h, "best_epoch": result.best_epoch, "stopped_early": result.stopped_early,
                        "n_train": result.n_train, "n_val": result.n_val, "wall_time_s": round(result.wall_time_s, 2)})


def _write_curve(run_dir: Path, rows: list[dict], extra_fields: list[str]) -> None:
    revs = sorted({r.get("git_rev") or "" for r in rows} - {""}) or ["not recorded"]
    write_iteration_curve(
        run_dir, rows, CURVE_FIELDS + extra_fields,
        [("iteration", iteration_label), ("expert share", lambda r: r["beta"]),
         ("decisions (new / total)", lambda r: f"{r['decisions_new']} / {r['decisions_total']}"),
         ("BC epochs", lambda r: r["bc_epochs"]), ("collect s", lambda r: r["collect_s"]), ("BC s", lambda r: r["bc_s"]),
         ("validate s", lambda r: r["validate_s"]), ("success", lambda r: f"{float(r['val_success']):.3f}"),
         ("deadlocks", lambda r: f"{float(r['val_deadlock']):.3f}")]
        + [(f.replace("val_success_", "success "), lambda r, f=f: f"{float(r[f]):.3f}") for f in extra_fields],
        lambda n, wall: f"# Imitation loop: validation success per iteration\n\n{n} iterations, {wall:.0f} s wall time in "
        "all (collection + cloning + validation). Validation seeds 900+, never the test seeds 0-49.\n\n",
        f"\n\n- git revision(s) of the code that produced the rows: {', '.join(f'`{r}`' for r in revs)}\n",
        lambda path, rows: _plot_curve(path, rows, extra_fields))


def _plot_curve(path: Path, rows: list[dict], extra_fields: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_flatland.reporting import save_figure

    it = [int(r["iteration"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(it, [float(r["val_success"]) for r in rows], "k-o", label="mean success")
    for f in extra_fields:
        ax.plot(it, [float(r[f]) for r in rows], "--.", label=f.replace("val_success_", "level "))
    ax.plot(it, [float(r["val_deadlock"]) for r in rows], "r:x", label="mean deadlocks")
    ax.set_xlabel("DAgger iteration (-1: the starting models)" if min(it) < 0 else "DAgger iteration")
    ax.set_ylabel("rate on validation seeds")
    ax.set_ylim(0, 1)
    ax.set_xticks(it)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def _keep_best(run_dir: Path, cfg: DaggerConfig, rows: list[dict]) -> None:
    best = max(rows, key=lambda r: (float(r["val_success"]), int(r["iteration"])))
    k = int(best["iteration"])
    for layer in cfg.learn:
        src = Path(cfg.init[layer]) if k < 0 else run_dir / f"iter_{k}" / f"{layer}.zip"
        shutil.copyfile(src, run_dir / f"{layer}.zip")
    (run_dir / "best_iteration.txt").write_text(f"{k}\n" if k >= 0 else "-1 (the starting models: no iteration beat them)\n")
