"""Action distribution of a monolithic policy: how its Flatland actions split on and off the map.

The paper's motivation: a monolithic policy over Flatland's five actions spends most of its decisions
off the map, where only DO_NOTHING (wait) and MOVE_FORWARD (dispatch) are allowed, and dispatches
rarely. Each decision of the :class:`~sb3_flatland.envs.monolithic.MonolithicView` is put in one of
three classes (:data:`CLASSES`) and its Flatland action is counted:

- OFF-MAP: the deciding train is not on the map (a dispatch decision);
- ON-MAP BRANCH: the train is at a decision point (a state with more than one exit,
  ``sim.graph.is_decision``), where it can take its planned or its alternative branch or stop;
- ON-MAP HOLDING: the train is on the map but not at a decision point — a holding decision of the
  decision set (under ``"signals"`` the last two cells before a junction: planned move or stop only;
  under ``"every_cell"`` any other cell). Empty under the paper's ``"decision_points"``.

Which on-map states ask at all is the view's decision set (:mod:`sb3_flatland.sim.decision_sets`,
default ``"signals"``); the paper's set is ``"decision_points"``.

The policy is a trained monolithic MaskablePPO model (deterministic, with the view's masks) or, with
no model, a seeded uniformly random choice among the allowed actions (label ``"random"``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
from flatland.envs.rail_env_action import RailEnvActions

from sb3_flatland.levels import LevelLike, check_seed, get_level
from sb3_flatland.reporting import bootstrap_ci, save_figure
from sb3_flatland.sim.decision_sets import DEFAULT_DECISION_SET, check_decision_set

ACTION_NAMES = [a.name for a in sorted(RailEnvActions, key=lambda a: a.value)][:5]
#: Decision classes, in the order of the ``class`` axis of :attr:`ActionDistribution.counts`.
CLASSES = ("off_map", "on_map_branch", "on_map_holding")
#: Readable name of each class (report and plot).
CLASS_LABELS = {"off_map": "OFF-MAP", "on_map_branch": "ON-MAP BRANCH", "on_map_holding": "ON-MAP HOLDING"}
_OFF, _BRANCH, _HOLDING = range(len(CLASSES))
_DEPART = RailEnvActions.MOVE_FORWARD.value


@dataclass
class ActionDistribution:
    """Decisions of a monolithic policy, counted per episode, class and Flatland action.

    ``counts`` is int64 ``[episode, 3, 5]``: the class axis follows :data:`CLASSES` (0 OFF-MAP, 1 ON-MAP
    BRANCH at a decision point, 2 ON-MAP HOLDING elsewhere on the map), the action axis
    :data:`ACTION_NAMES` (Flatland action values 0-4). ``decision_set`` is the view's decision set.
    """

    level: str
    policy: str
    seeds: list[int]
    counts: np.ndarray
    decision_set: str = DEFAULT_DECISION_SET

    @property
    def totals(self) -> np.ndarray:
        """``[3, 5]`` counts summed over episodes."""
        return self.counts.sum(axis=0)

    @property
    def n_decisions(self) -> int:
        return int(self.counts.sum())

    def class_shares(self) -> dict[str, float]:
        """Share of decisions in each class of :data:`CLASSES` (sums to 1; NaN without decisions)."""
        per = self.totals.sum(axis=1).astype(float)
        total = per.sum()
        return {c: (float(per[i] / total) if total else math.nan) for i, c in enumerate(CLASSES)}

    def action_shares(self, cls: str) -> dict[str, float]:
        """Share of each Flatland action within one class (sums to 1 when it has decisions)."""
        row = self.totals[CLASSES.index(cls)].astype(float)
        total = row.sum()
        return {n: (float(row[i] / total) if total else math.nan) for i, n in enumerate(ACTION_NAMES)}

    def departure_fraction(self) -> float:
        """Fraction of off-map actions that are departures (MOVE_FORWARD), pooled over all decisions."""
        row = self.totals[0]
        return float(row[_DEPART] / row.sum()) if row.sum() else math.nan

    def departure_fraction_ci(self) -> tuple[float, float, float]:
        """Mean [95% bootstrap CI] over episodes of the per-episode departure fraction."""
        off = self.counts[:, 0, :]
        per = [float(r[_DEPART] / r.sum()) for r in off if r.sum()]
        return bootstrap_ci(per)


def collect_action_distribution(
    level: LevelLike,
    episodes: int,
    model: Any = None,
    seed: int = 0,
    seed_start: int = 0,
    progress: bool = False,
    label: Optional[str] = None,
    decision_set: str = DEFAULT_DECISION_SET,
) -> ActionDistribution:
    """Play ``episodes`` episodes (level seeds ``seed_start, seed_start + 1, ...``) of the MonolithicView.

    :param model: an SB3 model of the monolithic view (predicted deterministically with the view's
        masks); None plays a uniformly random allowed action with an RNG seeded by ``seed``.
    :param decision_set: the view's decision set, a name of
        :data:`~sb3_flatland.sim.decision_sets.DECISION_SETS` (default ``"signals"``).
    :raises UnknownNameError: for an unknown level or decision set.
    """
    from sb3_flatland.envs.monolithic import MonolithicView

    lvl = get_level(level)
    check_decision_set(decision_set)
    seeds = [check_seed(seed_start + i) for i in range(episodes)]
    env = MonolithicView(lvl, seeds=seeds, decision_set=decision_set)
    rng = np.random.default_rng(seed)
    maskable = model is not None and "Maskable" in type(model.policy).__name__
    counts = np.zeros((episodes, len(CLASSES), 5), dtype=np.int64)
    played: list[int] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=episodes, desc=f"level {lvl.name} episodes", unit="ep")
    for ep in range(episodes):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, info = env.reset(options={"level_seed": seeds[ep]})
            while True:
                mask = env.action_masks()
                handle = info["handle"]
                pos = int(env.sim.positions[handle])
                if pos < 0:
                    cls = _OFF
                elif env.sim.graph.is_decision[pos]:
                    cls = _BRANCH
                else:
                    cls = _HOLDING
                if model is None:
                    action = int(rng.choice(np.flatnonzero(mask)))
                else:
                    if maskable:
                        a, _ = model.predict(obs, deterministic=True, action_masks=mask)
                    else:
                        a, _ = model.predict(obs, deterministic=True)
                    action = int(np.asarray(a).reshape(-1)[0])
                    if not mask[action]:  # an unmasked PPO: the view's fallback
                        action = int(np.flatnonzero(mask)[0])
                counts[ep, cls, action] += 1
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
        played.append(env.level_seed)
        if bar is not None:
            bar.set_postfix_str(f"seed {env.level_seed}: {int(counts[ep].sum())} decisions")
            bar.update(1)
    if bar is not None:
        bar.close()
    return ActionDistribution(lvl.name, label or ("random" if model is None else "model"), played, counts, decision_set)


def markdown_report(dist: ActionDistribution, provenance_md: str = "") -> str:
    shares = dist.class_shares()
    dep, dlo, dhi = dist.departure_fraction_ci()
    tot = dist.totals
    lines = [
        f"# Action distribution, level {dist.level}, policy `{dist.policy}`",
        "",
        f"{len(dist.seeds)} episodes (level seeds {dist.seeds[0]}-{dist.seeds[-1]}), {dist.n_decisions} decisions of the "
        f"MonolithicView under decision set `{dist.decision_set}` (Flatland actions; OFF-MAP: the deciding train is not "
        "on the map; ON-MAP BRANCH: it is at a decision point, a state with more than one exit; ON-MAP HOLDING: it is "
        "on the map elsewhere, a holding decision of the decision set).",
        "",
        *(f"- {CLASS_LABELS[c]} decisions: {_pct(shares[c])} ({int(tot[i].sum())})" for i, c in enumerate(CLASSES)),
        f"- fraction of off-map actions that are departures (MOVE_FORWARD): {dist.departure_fraction():.1%} pooled; "
        f"per-episode mean {_pct(dep)} [95% bootstrap CI {_pct(dlo)}, {_pct(dhi)}] (paper: < 15%)",
        "",
        "| class | " + " | ".join(ACTION_NAMES) + " | decisions |",
        "|---|" + "---|" * (len(ACTION_NAMES) + 1),
    ]
    for i, cls in enumerate(CLASSES):
        a = dist.action_shares(cls)
        cells = [f"{_pct(a[n])} ({int(tot[i, j])})" for j, n in enumerate(ACTION_NAMES)]
        lines.append(f"| {CLASS_LABELS[cls]} | " + " | ".join(cells) + f" | {int(tot[i].sum())} |")
    if provenance_md:
        lines += ["", "## Provenance", "", provenance_md]
    return "\n".join(lines) + "\n"


def _pct(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.1%}"


def plot(dist: ActionDistribution, path: Path | str) -> Path:
    """Left: share of decisions per class; then one Flatland action histogram per class."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_cls = len(CLASSES)
    fig, axes = plt.subplots(1, n_cls + 1, figsize=(4 + 4.5 * n_cls, 4), gridspec_kw={"width_ratios": [1.3] + [2] * n_cls})
    shares = dist.class_shares()
    colours = plt.get_cmap("tab10")
    vals = [0.0 if math.isnan(shares[c]) else shares[c] for c in CLASSES]
    bars = axes[0].bar([CLASS_LABELS[c].replace(" ", "\n") for c in CLASSES], vals, color=[colours(i) for i in range(n_cls)])
    axes[0].bar_label(bars, labels=[_pct(shares[c]) for c in CLASSES], fontsize=8)
    axes[0].set_ylim(0, 1.1)
    axes[0].set_title("decisions")
    axes[0].tick_params(axis="x", labelsize=8)
    short = [n.replace("MOVE_", "").replace("_MOVING", "").replace("DO_NOTHING", "NOOP") for n in ACTION_NAMES]
    for i, (ax, cls) in enumerate(zip(axes[1:], CLASSES)):
        a = dist.action_shares(cls)
        vals = [0.0 if math.isnan(a[n]) else a[n] for n in ACTION_NAMES]
        b = ax.bar(short, vals, color=colours(i))
        ax.bar_label(b, labels=[_pct(v) for v in vals], fontsize=8)
        ax.set_ylim(0, 1.1)
        ax.set_title(f"{CLASS_LABELS[cls]} actions ({int(dist.totals[i].sum())})")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Monolithic action distribution, level {dist.level}, policy {dist.policy}, "
                 f"decision set {dist.decision_set}, {len(dist.seeds)} episodes")
    return save_figure(fig, path)
