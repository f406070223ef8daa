"""Action distribution of a monolithic policy: how its Flatland actions split on and off the map.

The paper's motivation: a monolithic policy over Flatland's five actions spends most of its decisions
off the map, where only DO_NOTHING (wait) and MOVE_FORWARD (dispatch) are allowed, and dispatches
rarely. Each decision of the :class:`~sb3_flatland.envs.monolithic.MonolithicView` is classified as
OFF-MAP (the deciding train is not on the map) or ON-MAP, and its Flatland action is counted.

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

ACTION_NAMES = [a.name for a in sorted(RailEnvActions, key=lambda a: a.value)][:5]
CLASSES = ("off_map", "on_map")
_DEPART = RailEnvActions.MOVE_FORWARD.value


@dataclass
class ActionDistribution:
    """``counts[episode, class, action]``: decisions per episode, class (0 off-map, 1 on-map) and Flatland action."""

    level: str
    policy: str
    seeds: list[int]
    counts: np.ndarray

    @property
    def totals(self) -> np.ndarray:
        """``[2, 5]`` counts summed over episodes."""
        return self.counts.sum(axis=0)

    @property
    def n_decisions(self) -> int:
        return int(self.counts.sum())

    def class_shares(self) -> dict[str, float]:
        """Share of decisions OFF-MAP / ON-MAP (sums to 1)."""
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
) -> ActionDistribution:
    """Play ``episodes`` episodes (level seeds ``seed_start, seed_start + 1, ...``) of the MonolithicView.

    :param model: an SB3 model of the monolithic view (predicted deterministically with the view's
        masks); None plays a uniformly random allowed action with an RNG seeded by ``seed``.
    """
    from sb3_flatland.envs.monolithic import MonolithicView

    lvl = get_level(level)
    seeds = [check_seed(seed_start + i) for i in range(episodes)]
    env = MonolithicView(lvl, seeds=seeds)
    rng = np.random.default_rng(seed)
    maskable = model is not None and "Maskable" in type(model.policy).__name__
    counts = np.zeros((episodes, 2, 5), dtype=np.int64)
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
                off_map = env.sim.positions[handle] < 0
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
                counts[ep, 0 if off_map else 1, action] += 1
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
        played.append(env.level_seed)
        if bar is not None:
            bar.set_postfix_str(f"seed {env.level_seed}: {int(counts[ep].sum())} decisions")
            bar.update(1)
    if bar is not None:
        bar.close()
    return ActionDistribution(lvl.name, label or ("random" if model is None else "model"), played, counts)


def markdown_report(dist: ActionDistribution, provenance_md: str = "") -> str:
    shares = dist.class_shares()
    dep, dlo, dhi = dist.departure_fraction_ci()
    tot = dist.totals
    lines = [
        f"# Action distribution, level {dist.level}, policy `{dist.policy}`",
        "",
        f"{len(dist.seeds)} episodes (level seeds {dist.seeds[0]}-{dist.seeds[-1]}), {dist.n_decisions} decisions of the "
        "MonolithicView (Flatland actions; OFF-MAP: the deciding train is not on the map).",
        "",
        f"- OFF-MAP decisions: {shares['off_map']:.1%} ({int(tot[0].sum())})",
        f"- ON-MAP decisions: {shares['on_map']:.1%} ({int(tot[1].sum())})",
        f"- fraction of off-map actions that are departures (MOVE_FORWARD): {dist.departure_fraction():.1%} pooled; "
        f"per-episode mean {_pct(dep)} [95% bootstrap CI {_pct(dlo)}, {_pct(dhi)}] (paper: < 15%)",
        "",
        "| class | " + " | ".join(ACTION_NAMES) + " | decisions |",
        "|---|" + "---|" * (len(ACTION_NAMES) + 1),
    ]
    for i, cls in enumerate(CLASSES):
        a = dist.action_shares(cls)
        cells = [f"{_pct(a[n])} ({int(tot[i, j])})" for j, n in enumerate(ACTION_NAMES)]
        lines.append(f"| {cls.replace('_', '-').upper()} | " + " | ".join(cells) + f" | {int(tot[i].sum())} |")
    if provenance_md:
        lines += ["", "## Provenance", "", provenance_md]
    return "\n".join(lines) + "\n"


def _pct(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.1%}"


def plot(dist: ActionDistribution, path: Path | str) -> Path:
    """Left: share of OFF-MAP vs ON-MAP decisions; middle/right: Flatland action histogram per class."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4), gridspec_kw={"width_ratios": [1, 2, 2]})
    shares = dist.class_shares()
    colours = plt.get_cmap("tab10")
    bars = axes[0].bar(["OFF-MAP", "ON-MAP"], [shares["off_map"], shares["on_map"]], color=[colours(0), colours(1)])
    axes[0].bar_label(bars, labels=[_pct(shares["off_map"]), _pct(shares["on_map"])], fontsize=8)
    axes[0].set_ylim(0, 1.1)
    axes[0].set_title("decisions")
    short = [n.replace("MOVE_", "").replace("_MOVING", "").replace("DO_NOTHING", "NOOP") for n in ACTION_NAMES]
    for ax, i, cls in ((axes[1], 0, "off_map"), (axes[2], 1, "on_map")):
        a = dist.action_shares(cls)
        vals = [0.0 if math.isnan(a[n]) else a[n] for n in ACTION_NAMES]
        b = ax.bar(short, vals, color=colours(i))
        ax.bar_label(b, labels=[_pct(v) for v in vals], fontsize=8)
        ax.set_ylim(0, 1.1)
        ax.set_title(f"{cls.replace('_', '-').upper()} actions ({int(dist.totals[i].sum())})")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Monolithic action distribution, level {dist.level}, policy {dist.policy}, {len(dist.seeds)} episodes")
    return save_figure(fig, path)
