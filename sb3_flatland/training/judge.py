"""Training the judge on its own roll-outs: release, see what happened, refit, choose the threshold, repeat.

One round of :func:`train_judge`:

1. **Roll-outs.** The current judge (round 0: the conflict-aware rule) dispatches behind the router on training
   seeds, under the run's simulator options, releasing a train it would hold with probability ``explore`` (so that
   the data also holds releases the judge would not make). Every release is recorded with its features.
2. **Labels.** When the episode ends, each release is labelled with what happened to the released train: 1 if it
   arrived, else 0 (:func:`release_labels`).
3. **Fit.** A fresh :class:`~sb3_flatland.nets.judge.JudgeNet` is fitted on the releases of every round so far
   (the data are aggregated, as in DAgger), with a held-out tenth for its log-loss and AUC.
4. **Threshold.** Each (threshold, margin) of a grid is played on the validation seeds; the one with the highest
   mean success becomes the judge's, and the round's judge is saved. The margin is how sure the judge must be to
   overrule the conflict-aware rule (:class:`~sb3_flatland.controllers.judge.JudgeDispatcher`).

The run folder holds ``config.yml`` (with the command), ``data/round_R.npz`` (features, labels, the round's simulator
steps and, for advantage labels, the trains each release gained), ``round_R.judge``, ``best.judge``
(the round of highest validation success) and ``curve.csv`` / ``curve.png``; an interrupted run
resumes from its last complete round.
"""

from __future__ import annotations

import csv
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np
import torch
import yaml

from sb3_flatland.controllers.base import Controller, HierarchicalController
from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
from sb3_flatland.controllers.judge import JudgeDispatcher
from sb3_flatland.errors import ResultsFileError
from sb3_flatland.evaluation import make_simulator, play_out, run_episode
from sb3_flatland.levels import get_level, validation_seeds
from sb3_flatland.nets.judge import JudgeNet, load_judge, save_judge
from sb3_flatland.observations.judge import N_JUDGE_FEATURES, ReleaseFeatures
from sb3_flatland.parallel import run_tasks
from sb3_flatland.registry import resolve_partner
from sb3_flatland.reporting import git_revision, save_figure
from sb3_flatland.sim.conflicts import Reservations
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

#: First level seed of round 0's roll-outs; round ``r`` uses ``TRAIN_SEED_START + r * 100_000 + ...``, beyond the
#: validation (900-999) and test (0-49) seeds.
TRAIN_SEED_START = 10_000
_DISPATCH = int(DispatchAction.DISPATCH)
#: What a judge can learn to predict (:class:`JudgeConfig`'s ``label``).
LABELS = ("arrival", "advantage")


@dataclass(frozen=True)
class JudgeConfig:
    """A judge training run.

    :param router: the routing part the judge dispatches for (a partner spec: ``greedy``, a routing model ``.zip``).
    :param levels: level names of the roll-outs and the validation.
    :param rounds: roll-out / fit / threshold rounds.
    :param episodes: roll-out episodes per level and round.
    :param explore: probability of releasing a train the judge would hold, in the roll-outs.
    :param validation_seeds: validation seeds per level for the threshold.
    :param thresholds: the threshold grid.
    :param margins: the margin grid (how sure the judge must be to overrule the conflict-aware rule); every
        (threshold, margin) pair is played on the validation seeds.
    :param hidden: widths of the network's hidden layers.
    :param epochs: passes over the data per fit.
    :param lr: Adam's learning rate.
    :param seed: seed of the fits and of the exploration.
    :param decision_set: the simulator's decision set.
    :param shield: run the simulator under the shield.
    :param label: what a release is labelled with: ``arrival`` (the released train arrived: 1, else 0) or
        ``advantage`` (the episode played on twice from the decision, the train released and held, the rest by the
        current dispatcher: 1 if releasing delivers more trains, 0 if fewer, 0.5 if as many).
    :param samples: with ``advantage``, the decisions per roll-out episode played on both ways.
    """

    router: str = "greedy"
    levels: tuple = ("1", "2", "3", "4")
    rounds: int = 4
    episodes: int = 30
    explore: float = 0.1
    validation_seeds: int = 10
    thresholds: tuple = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
    margins: tuple = (0.0,)
    hidden: tuple = (64, 64)
    epochs: int = 30
    lr: float = 1e-3
    seed: int = 0
    decision_set: str = "signals"
    shield: bool = True
    label: str = "arrival"
    samples: int = 20

    def __post_init__(self) -> None:
        if self.label not in LABELS:
            raise ValueError(f"label={self.label!r}: use one of {', '.join(LABELS)}")
        for name in ("rounds", "episodes", "validation_seeds", "epochs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 1")
        if not 0.0 <= self.explore <= 1.0:
            raise ValueError(f"explore={self.explore!r} must be in [0, 1]")
        for name in ("thresholds", "margins"):
            grid = getattr(self, name)
            if not grid or not all(0.0 <= t <= 1.0 for t in grid):
                raise ValueError(f"{name} {grid!r} must be a non-empty list of values in [0, 1]")
        for level in self.levels:
            get_level(level)
        validation_seeds(self.validation_seeds)
        self.options  # checks the decision set
        resolve_partner(self.router, DecisionKind.ROUTING)  # an unknown router fails before any roll-out

    @property
    def options(self) -> SimOptions:
        """The simulator's options of the run."""
        return SimOptions(self.decision_set, self.shield)

    def as_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def release_labels(sim: Simulator, releases: Sequence[tuple]) -> np.ndarray:
    """int8 ``[len(releases)]``: 1 where the released train (each release's first item, its handle) arrived by the
    end of ``sim``'s episode, else 0 (deadlocked, stuck on the map, or still travelling at the end)."""
    agents = sim.env.agents
    return np.array([agents[r[0]].arrival_time is not None for r in releases], dtype=np.int8)


@dataclass(frozen=True)
class JudgeEpisode:
    """One episode of the judge behind a router.

    :param judge: a saved judge's path (None: the conflict-aware rule).
    :param threshold: its release threshold (None: the judge's own).
    :param margin: its margin (None: the judge's own).
    """

    router: str
    level: str
    seed: int
    options: SimOptions
    judge: Optional[str] = None
    threshold: Optional[float] = None
    explore: float = 0.0
    explore_seed: int = 0
    samples: int = 0
    margin: Optional[float] = None


@dataclass
class JudgeEpisodeResult:
    """What :func:`play_judge_episode` returns: the episode's metrics and its labelled releases
    (``features`` float32 ``[m, N_JUDGE_FEATURES]``, ``labels`` ``[m]`` in [0, 1])."""

    task: JudgeEpisode
    metrics: dict
    features: np.ndarray
    labels: np.ndarray
    #: Simulator steps the episode took, the played-on branches of advantage labels included (the data's budget).
    sim_steps: int = 0
    extra: dict = field(default_factory=dict)


def play_judge_episode(task: JudgeEpisode) -> JudgeEpisodeResult:
    """Play one episode of ``task`` (a worker function of :func:`~sb3_flatland.parallel.run_tasks`)."""
    torch.set_num_threads(1)
    judge = _dispatcher(task, record=True)
    controller = HierarchicalController(judge, resolve_partner(task.router, DecisionKind.ROUTING))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = make_simulator(controller, task.level, task.seed, options=task.options)
        metrics = run_episode(controller, sim)
    releases = judge.releases
    features = np.stack([r[2] for r in releases]) if releases else np.zeros((0, N_JUDGE_FEATURES), np.float32)
    return JudgeEpisodeResult(task, metrics.as_dict(), features.astype(np.float32), release_labels(sim, releases),
                              sim.elapsed_steps)


def _dispatcher(task: JudgeEpisode, record: bool = False) -> Controller:
    if task.judge is None and not record and task.explore == 0.0:
        return ConflictAwareDispatcher()  # the rule's answers (tested), without building the judge's features
    net = load_judge(task.judge)[0] if task.judge is not None else None
    return JudgeDispatcher(net, task.threshold, explore=task.explore, seed=task.explore_seed, record=record,
                           margin=task.margin)


def play_on(sim: Simulator, controller: Controller, first: dict[int, int]) -> int:
    """Step ``sim`` with the answers ``first``, then play it to the end with ``controller``; the trains arrived."""
    sim.step(first)
    play_out(controller, sim)
    return int(sim.metrics().n_arrived)


def release_advantage(sim: Simulator, controller: Controller, answers: dict[int, int], handle: int) -> tuple[int, int]:
    """(trains delivered by the end when ``handle`` is released now minus when it is held now, the simulator steps
    the two played-on episodes took), every other answer of this timestep ``answers`` and every later one
    ``controller``'s; ``sim`` is left as it was."""
    snap, now = sim.snapshot(), sim.elapsed_steps
    delivered, steps = [], 0
    for action in (int(DispatchAction.DISPATCH), int(DispatchAction.WAIT)):
        delivered.append(play_on(sim, controller, {**answers, handle: action}))
        steps += sim.elapsed_steps - now
        sim.restore(snap)
    return delivered[0] - delivered[1], steps


def play_advantage_episode(task: JudgeEpisode) -> JudgeEpisodeResult:
    """Play one episode with ``task``'s dispatcher; at ``task.samples`` dispatch decisions drawn at random, play the
    episode on both ways (:func:`release_advantage`) and label the decision 1 (releasing delivers more), 0 (fewer) or
    0.5 (as many). The features are the judge's, with the trains of lower handle this dispatcher releases in the
    same timestep counted as released before it."""
    torch.set_num_threads(1)
    dispatcher = _dispatcher(task)
    controller = HierarchicalController(dispatcher, resolve_partner(task.router, DecisionKind.ROUTING))
    features = ReleaseFeatures()
    gen = np.random.default_rng(task.explore_seed)
    rows, labels, advantages, extra_steps = [], [], [], 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = make_simulator(controller, task.level, task.seed, options=task.options)
        controller.reset(sim)
        # Draw the sampled timesteps' share so that about ``samples`` decisions are labelled per episode.
        rate = min(1.0, task.samples / max(1, sim.n_trains * 3))
        while not sim.done:
            pending = sim.pending
            answers = controller.act(sim, pending) if pending else {}
            free = [d.handle for d in pending if d.kind == DecisionKind.DISPATCH and d.mask[_DISPATCH]]
            if free and len(labels) < task.samples and gen.random() < rate:
                h = free[int(gen.integers(len(free)))]
                before = [g for g in free if g < h and answers[g] == _DISPATCH]
                released = Reservations(sim, handles=[])
                for g in before:
                    released.add(g, sim.planned_path(g), offset=1)
                rows.append(features.with_released(sim, features.build(sim, [h])[0], h, released, len(before)))
                adv, steps = release_advantage(sim, controller, answers, h)
                extra_steps += steps
                advantages.append(adv)
                labels.append(0.5 if adv == 0 else float(adv > 0))
            sim.step(answers)
    x = np.stack(rows).astype(np.float32) if rows else np.zeros((0, N_JUDGE_FEATURES), np.float32)
    return JudgeEpisodeResult(task, sim.metrics().as_dict(), x, np.asarray(labels, np.float32),
                              sim.elapsed_steps + extra_steps, {"advantage": advantages})


def fit_judge(x: np.ndarray, y: np.ndarray, hidden: Sequence[int] = (64, 64), epochs: int = 30, lr: float = 1e-3,
              seed: int = 0, holdout: float = 0.1) -> tuple[JudgeNet, dict]:
    """A fresh judge fitted to releases ``x`` (float32 ``[m, N_JUDGE_FEATURES]``) and outcomes ``y`` ({0, 1}
    ``[m]``) by binary cross-entropy, and its held-out ``{"logloss", "auc", "positive_rate", "samples"}``.

    :raises ValueError: for fewer than 20 releases, or releases of one outcome only.
    """
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    if len(x) < 20 or y.min() == y.max():
        raise ValueError(f"{len(x)} releases with outcomes {sorted(set(y.tolist()))}: too few to fit a judge")
    gen = np.random.default_rng(seed)
    order = gen.permutation(len(x))
    n_hold = max(1, int(holdout * len(x)))
    hold, fit = order[:n_hold], order[n_hold:]
    torch.manual_seed(seed)
    net = JudgeNet(x.shape[1], hidden)
    net.set_standardisation(x[fit])
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=1e-5)
    xt, yt = torch.as_tensor(x[fit]), torch.as_tensor(y[fit])
    loss_fn = torch.nn.BCEWithLogitsLoss()
    batch = 256
    for _ in range(epochs):
        perm = torch.as_tensor(gen.permutation(len(fit)))
        for i in range(0, len(fit), batch):
            idx = perm[i:i + batch]
            opt.zero_grad()
            loss_fn(net(xt[idx]), yt[idx]).backward()
            opt.step()
    net.eval()
    p = np.clip(net.predict(x[hold]), 1e-6, 1 - 1e-6)
    logloss = float(-np.mean(y[hold] * np.log(p) + (1 - y[hold]) * np.log(1 - p)))
    decided = y[hold] != 0.5  # advantage labels: ties are neither
    return net, {"logloss": logloss, "auc": auc(y[hold][decided], p[decided]), "positive_rate": float(y.mean()), "samples": int(len(x))}


def auc(y: np.ndarray, p: np.ndarray) -> float:
    """Area under the ROC curve of scores ``p`` for labels ``y`` (ties counted half; nan with one class)."""
    y = np.asarray(y) > 0
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if not n_pos or not n_neg:
        return float("nan")
    order = np.argsort(p, kind="stable")
    ranks = np.empty(len(p))
    sp = np.asarray(p)[order]
    # average ranks of ties
    _, first, counts = np.unique(sp, return_index=True, return_counts=True)
    avg = first + (counts - 1) / 2.0 + 1
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def check_run_folder(out: Path, config: dict, command: str) -> None:
    """Make run folder ``out`` with its ``config.yml`` (``config``, ``command``, the git revision), or check that the
    one there is of the same ``config``, so that a rerun resumes it.

    :raises ResultsFileError: where ``out`` holds another run.
    """
    path = out / "config.yml"
    if path.is_file():
        saved = (yaml.safe_load(path.read_text()) or {}).get("config")
        if saved != config:
            raise ResultsFileError(f"{path} is of another run ({saved}); use another folder")
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({"config": config, "command": command, "git_revision": git_revision()},
                                   sort_keys=False))


def play_episodes(tasks: Sequence[JudgeEpisode], what: str, workers: int = 1, backend: str = "local",
                  progress: bool = True, worker=play_judge_episode) -> Iterator[JudgeEpisodeResult]:
    """``worker(task)`` for every task on ``workers`` processes of ``backend``, the largest levels first, yielded as
    each ends (behind a progress bar named ``what`` where ``progress``)."""
    results = run_tasks(worker, tasks, workers, backend, order=lambda t: -get_level(t.level).n_trains)
    if progress:
        from tqdm import tqdm

        results = tqdm(results, total=len(tasks), desc=what, unit="ep")
    return results


def best_setting(scores: dict[tuple[float, float], float]) -> tuple[float, float]:
    """The (threshold, margin) of highest success in ``scores``; ties go to the larger margin (closer to the rule),
    then to the lower threshold."""
    return max(scores, key=lambda tm: (round(scores[tm], 6), tm[1], -tm[0]))


class JudgeRun:
    """A resumable judge training run in ``out_dir`` (see the module docstring).

    :param config: the run's :class:`JudgeConfig`.
    :param workers: roll-out processes (:func:`~sb3_flatland.parallel.run_tasks`).
    :param backend: ``local`` or ``ray``.
    :param progress: show a progress bar per stage.
    :param command: the command line recorded in ``config.yml``.
    """

    def __init__(self, config: JudgeConfig, out_dir: Path | str, workers: int = 1, backend: str = "local",
                 progress: bool = True, command: str = "") -> None:
        self.config, self.out = config, Path(out_dir)
        self.workers, self.backend, self.progress, self.command = workers, backend, progress, command

    # ------------------------------------------------------------- the folder
    def judge_path(self, r: int) -> Path:
        return self.out / f"round_{r}.judge"

    def _data_path(self, r: int) -> Path:
        return self.out / "data" / f"round_{r}.npz"

    def _curve_rows(self) -> list[dict]:
        path = self.out / "curve.csv"
        if not path.is_file():
            return []
        with path.open(newline="") as f:
            return list(csv.DictReader(f))

    # ------------------------------------------------------------ the stages
    def _play(self, tasks: list[JudgeEpisode], what: str, worker=play_judge_episode) -> Iterator[JudgeEpisodeResult]:
        return play_episodes(tasks, what, self.workers, self.backend, self.progress, worker)

    def rollouts(self, r: int, judge: Optional[str]) -> None:
        """Round ``r``'s roll-outs with ``judge`` (None: the rule), saved to ``data/round_r.npz``."""
        c = self.config
        advantage = c.label == "advantage"
        tasks = [JudgeEpisode(c.router, str(level), TRAIN_SEED_START + r * 100_000 + li * 10_000 + i, c.options, judge,
                              explore=0.0 if advantage else c.explore, explore_seed=c.seed * 1_000_003 + r * 10_007 + i,
                              samples=c.samples if advantage else 0)
                 for li, level in enumerate(c.levels) for i in range(c.episodes)]
        xs, ys, success, steps, deltas = [], [], [], 0, []
        worker = play_advantage_episode if advantage else play_judge_episode
        for res in self._play(tasks, f"round {r}: roll-outs", worker):
            xs.append(res.features)
            ys.append(res.labels)
            success.append(res.metrics["success_rate"])
            steps += res.sim_steps
            deltas += res.extra.get("advantage", [])
        path = self._data_path(r)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path.with_suffix(".tmp.npz"), features=np.concatenate(xs), labels=np.concatenate(ys),
                            rollout_success=np.asarray(success), sim_steps=np.int64(steps),
                            advantage=np.asarray(deltas, dtype=np.int64))
        path.with_suffix(".tmp.npz").replace(path)

    def validate(self, judge: Optional[str], settings: Sequence[tuple]) -> dict:
        """``{(threshold, margin): {level: mean success}}`` of ``judge`` on the validation seeds, for each setting
        (None: the judge's own)."""
        c = self.config
        tasks = [JudgeEpisode(c.router, str(level), s, c.options, judge, t, margin=m)
                 for t, m in settings for level in c.levels for s in validation_seeds(c.validation_seeds)]
        got: dict = {tm: {str(level): [] for level in c.levels} for tm in settings}
        for res in self._play(tasks, "validation"):
            got[(res.task.threshold, res.task.margin)][res.task.level].append(res.metrics["success_rate"])
        return {tm: {lv: float(np.mean(v)) for lv, v in per.items()} for tm, per in got.items()}

    def run(self) -> Path:
        """Play every round not done yet; return the path of the best judge."""
        c = self.config
        check_run_folder(self.out, c.as_dict(), self.command)
        rows = self._curve_rows()
        if not rows:
            rule = self.validate(None, [(None, None)])[(None, None)]
            rows.append(self._row(-1, None, rule, {}))
            self._write_curve(rows)
        for r in range(c.rounds):
            if self.judge_path(r).is_file() and any(int(row["round"]) == r for row in rows):
                continue
            previous = str(self.judge_path(r - 1)) if r > 0 else None
            if not self._data_path(r).is_file():
                self.rollouts(r, previous)
            xs, ys, steps = [], [], 0
            for q in range(r + 1):
                with np.load(self._data_path(q)) as d:
                    xs.append(d["features"])
                    ys.append(d["labels"])
                    steps += int(d["sim_steps"]) if "sim_steps" in d.files else 0
            net, stats = fit_judge(np.concatenate(xs), np.concatenate(ys), c.hidden, c.epochs, c.lr, c.seed + r)
            stats["sim_steps"] = steps
            # Saved before the validation, whose workers load it, and again with the threshold and margin it chose.
            save_judge(net, self.judge_path(r), {"round": r, **stats})
            grid = [(float(t), float(m)) for t in c.thresholds for m in c.margins]
            scores = self.validate(str(self.judge_path(r)), grid)
            best = best_setting({tm: float(np.mean(list(scores[tm].values()))) for tm in grid})
            net.threshold, net.margin = best
            save_judge(net, self.judge_path(r), {"round": r, **stats, "threshold_scores": {
                f"{t:g}/{m:g}": v for (t, m), v in scores.items()}, "config": c.as_dict()})
            rows.append(self._row(r, best, scores[best], stats))
            self._write_curve(rows)
        best_row = max((row for row in rows if int(row["round"]) >= 0), key=lambda row: float(row["mean_success"]))
        best = self.out / "best.judge"
        net, meta = load_judge(self.judge_path(int(best_row["round"])))
        save_judge(net, best, meta)
        return best

    def _row(self, r: int, setting: Optional[tuple], success: dict, stats: dict) -> dict:
        row = {"round": r, "threshold": "" if setting is None else setting[0],
               "margin": "" if setting is None else setting[1],
               "samples": stats.get("samples", ""), "sim_steps": stats.get("sim_steps", ""),
               "positive_rate": _fmt(stats.get("positive_rate")),
               "logloss": _fmt(stats.get("logloss")), "auc": _fmt(stats.get("auc")),
               "mean_success": _fmt(float(np.mean(list(success.values()))))}
        row.update({f"success_L{lv}": _fmt(v) for lv, v in success.items()})
        return row

    def _write_curve(self, rows: list[dict]) -> None:
        path = self.out / "curve.csv"
        with path.with_suffix(".tmp").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        path.with_suffix(".tmp").replace(path)
        plot_curve(rows, self.out / "curve.png", f"judge behind {self.config.router} ({self.config.label} labels)")


def plot_curve(rows: Sequence[dict], path: Path, title: str) -> Path:
    """Validation success per level against the round (round -1: the conflict-aware rule) as ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rounds = [int(r["round"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for key in [k for k in rows[0] if k.startswith("success_L")]:
        ax.plot(rounds, [float(r[key]) for r in rows], marker="o", label=f"level {key[len('success_L'):]}")
    ax.plot(rounds, [float(r["mean_success"]) for r in rows], color="black", linestyle="--", label="mean")
    ax.set_xticks(rounds, ["rule" if q < 0 else str(q) for q in rounds])
    ax.set_xlabel("round")
    ax.set_ylabel("validation success rate")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    return save_figure(fig, path)


def _fmt(v) -> str:
    return "" if v is None else f"{float(v):.4f}"
