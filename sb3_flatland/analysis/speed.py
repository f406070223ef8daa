"""Speed impact in Flatland-RL: active-train concurrency of constant vs fractional speed profiles.

A train is *active* at timestep ``t`` (timetable mode) when ``earliest_departure <= t <= latest_arrival``:
it is inside its operational window of the generated timetable. The *operational window* of an
episode is ``max(latest_arrival) - min(earliest_departure)`` over all its trains. In simulated mode
a controller plays the episode and a train is active at ``t`` when it stands on the map after
timestep ``t`` (states MOVING, STOPPED, MALFUNCTION); ``t = 0`` is the state after reset.

Confidence intervals: percentile bootstrap of the mean over seeds (2,000 resamples, seed 0), per
timestep for the curves, as :func:`sb3_flatland.reporting.bootstrap_ci` does for scalars.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.levels import Level, LevelLike, check_seed, get_level, make_env
from sb3_flatland.registry import make_controller
from sb3_flatland.reporting import bootstrap_ci, save_figure

#: The two profiles compared: the level as is (all trains speed 1) and the fractional profile.
PROFILES = ("constant", "fractional")
MODES = ("timetable", "simulated")
_ON_MAP = np.array([int(TrainState.MOVING), int(TrainState.STOPPED), int(TrainState.MALFUNCTION)])


def operational_window(earliest_departure: Sequence[int], latest_arrival: Sequence[int]) -> int:
    """``max(latest_arrival) - min(earliest_departure)`` over all trains of an episode."""
    return int(np.max(latest_arrival) - np.min(earliest_departure))


def active_counts(earliest_departure: Sequence[int], latest_arrival: Sequence[int], horizon: int) -> np.ndarray:
    """int64 ``[horizon + 1]``: number of trains with ``earliest_departure <= t <= latest_arrival`` for t = 0..horizon."""
    ed = np.asarray(earliest_departure, dtype=np.int64)
    la = np.asarray(latest_arrival, dtype=np.int64)
    delta = np.zeros(horizon + 2, dtype=np.int64)
    lo = np.clip(ed, 0, horizon + 1)
    hi = np.clip(la + 1, 0, horizon + 1)
    ok = la >= ed
    np.add.at(delta, lo[ok], 1)
    np.add.at(delta, hi[ok], -1)
    return np.cumsum(delta)[: horizon + 1]


def profile_level(level: LevelLike, profile: str) -> Level:
    """The level with ``profile`` ("constant": the level as is)."""
    lvl = get_level(level)
    return lvl if profile == "constant" else lvl.with_speed_profile(profile)


def timetable(level: LevelLike, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(earliest_departure, latest_arrival, max_episode_steps) of the (level, seed) env."""
    env = make_env(level, seed)
    ed = np.array([a.earliest_departure for a in env.agents], dtype=np.int64)
    la = np.array([a.latest_arrival for a in env.agents], dtype=np.int64)
    return ed, la, int(env._max_episode_steps)


def simulated_counts(level: LevelLike, seed: int, controller: str = "pp") -> tuple[np.ndarray, int]:
    """(trains on the map after each timestep t = 0..end, max_episode_steps) with ``controller`` playing."""
    from sb3_flatland.evaluation import make_simulator, run_episode

    ctrl = make_controller(controller)
    sim = make_simulator(ctrl, level, seed, skip_steps=False)
    counts = {sim.elapsed_steps: int(np.isin(sim.train_states, _ON_MAP).sum())}

    def record(s) -> None:
        counts[s.elapsed_steps] = int(np.isin(s.train_states, _ON_MAP).sum())

    run_episode(ctrl, sim, on_step=record)
    end = max(counts)
    out = np.zeros(end + 1, dtype=np.int64)
    last = 0
    for t in range(end + 1):
        last = counts.get(t, last)
        out[t] = last
    return out, sim.max_episode_steps


@dataclass
class ProfileResult:
    """Per-seed results of one speed profile; ``counts`` is ``[n_seeds, T]`` (zero-padded after an episode ends)."""

    profile: str
    n_trains: int
    seeds: list[int]
    windows: list[int]
    max_episode_steps: list[int]
    counts: np.ndarray
    earliest_departure: list[np.ndarray] = field(repr=False, default_factory=list)
    latest_arrival: list[np.ndarray] = field(repr=False, default_factory=list)

    @property
    def peaks(self) -> np.ndarray:
        """Peak concurrency of each seed."""
        return self.counts.max(axis=1)

    def curve(self, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean, low, high) per timestep: percentile bootstrap of the mean over seeds."""
        return bootstrap_curve(self.counts, n_boot=n_boot, seed=seed, level=level)

    def summary(self) -> dict:
        mean_curve = self.counts.mean(axis=0)
        w, wlo, whi = bootstrap_ci(self.windows)
        p, plo, phi = bootstrap_ci(self.peaks.astype(float).tolist())
        t, tlo, thi = bootstrap_ci([float(x) for x in self.max_episode_steps])
        return {
            "profile": self.profile, "seeds": len(self.seeds), "n_trains": self.n_trains,
            "window_mean": w, "window_lo": wlo, "window_hi": whi,
            "peak_mean": p, "peak_lo": plo, "peak_hi": phi,
            "peak_of_mean_curve": float(mean_curve.max()), "peak_of_mean_curve_t": int(mean_curve.argmax()),
            "t_max_mean": t, "t_max_lo": tlo, "t_max_hi": thi,
        }


def bootstrap_curve(counts: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95):
    """(mean, low, high) per column of ``counts`` ``[n_seeds, T]``; one set of resampled seeds for all columns."""
    x = np.asarray(counts, dtype=float)
    mean = x.mean(axis=0)
    if x.shape[0] < 2:
        return mean, mean.copy(), mean.copy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.shape[0], size=(n_boot, x.shape[0]))
    means = x[idx].mean(axis=1)
    alpha = (1 - level) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha], axis=0)
    return mean, lo, hi


@dataclass
class SpeedImpact:
    level: str
    mode: str
    controller: str | None
    results: dict[str, ProfileResult]

    def summaries(self) -> list[dict]:
        return [r.summary() for r in self.results.values()]


def speed_impact(
    level: LevelLike,
    seeds: Iterable[int],
    mode: str = "timetable",
    controller: str = "pp",
    profiles: Sequence[str] = PROFILES,
    progress: bool = False,
) -> SpeedImpact:
    """Active-train concurrency per timestep for each speed profile over ``seeds``."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} must be one of {', '.join(MODES)}")
    lvl = get_level(level)
    seeds = [check_seed(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must not be empty")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(seeds) * len(profiles), desc=f"level {lvl.name} {mode}", unit="ep")
    results: dict[str, ProfileResult] = {}
    for profile in profiles:
        plvl = profile_level(lvl, profile)
        rows, windows, tmax, eds, las = [], [], [], [], []
        for s in seeds:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ed, la, t_max = timetable(plvl, s)
                if mode == "timetable":
                    c = active_counts(ed, la, t_max)
                else:
                    c, _ = simulated_counts(plvl, s, controller)
            rows.append(c)
            windows.append(operational_window(ed, la))
            tmax.append(t_max)
            eds.append(ed)
            las.append(la)
            if bar is not None:
                bar.set_postfix_str(f"{profile} s{s}: window {windows[-1]}")
                bar.update(1)
        length = max(len(r) for r in rows)
        counts = np.zeros((len(rows), length), dtype=np.int64)
        for i, r in enumerate(rows):
            counts[i, : len(r)] = r
        results[profile] = ProfileResult(profile, plvl.n_trains, seeds, windows, tmax, counts, eds, las)
    if bar is not None:
        bar.close()
    return SpeedImpact(lvl.name, mode, controller if mode == "simulated" else None, results)


def _fmt(mean: float, lo: float, hi: float, digits: int = 1) -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def markdown_report(result: SpeedImpact, provenance_md: str = "") -> str:
    what = (
        "trains within their timetable window (earliest_departure <= t <= latest_arrival)"
        if result.mode == "timetable"
        else f"trains on the map, controller `{result.controller}`"
    )
    lines = [
        f"# Speed impact, level {result.level} ({result.mode})",
        "",
        f"Active trains: {what}. Operational window: max(latest_arrival) - min(earliest_departure) per episode. "
        "Values: mean [95% CI, percentile bootstrap over seeds]. Peak: per-seed maximum concurrency; "
        "peak of mean curve: maximum over t of the mean active count.",
        "",
        "| profile | seeds | trains | operational window [steps] | T_max [steps] | peak active (per seed) | peak of mean curve (share, at t) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in result.summaries():
        share = s["peak_of_mean_curve"] / s["n_trains"]
        lines.append(
            f"| {s['profile']} | {s['seeds']} | {s['n_trains']} | {_fmt(s['window_mean'], s['window_lo'], s['window_hi'])} | "
            f"{_fmt(s['t_max_mean'], s['t_max_lo'], s['t_max_hi'])} | {_fmt(s['peak_mean'], s['peak_lo'], s['peak_hi'])} | "
            f"{s['peak_of_mean_curve']:.1f} ({share:.0%}, t={s['peak_of_mean_curve_t']}) |"
        )
    lines += ["", "Paper (level 4, 10 seeds, timetable): ~64 active at once (80%) at constant speed vs ~46 with fractional speeds."]
    if provenance_md:
        lines += ["", "## Provenance", "", provenance_md]
    return "\n".join(lines) + "\n"


def plot(result: SpeedImpact, path: Path | str) -> Path:
    """Mean active trains vs timestep per profile with the 95% bootstrap CI band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    labels = {"constant": "speed=1", "fractional": "fract. speed"}
    for i, (profile, r) in enumerate(result.results.items()):
        mean, lo, hi = r.curve()
        t = np.arange(mean.size)
        colour = plt.get_cmap("tab10")(i)
        ax.plot(t, mean, color=colour, label=f"{labels.get(profile, profile)} (peak {mean.max():.1f})")
        ax.fill_between(t, lo, hi, color=colour, alpha=0.25, linewidth=0)
    n = next(iter(result.results.values())).n_trains
    ax.axhline(n, color="grey", linestyle=":", linewidth=1, label=f"{n} trains")
    n_seeds = len(next(iter(result.results.values())).seeds)
    what = "timetable windows" if result.mode == "timetable" else f"on map, {result.controller}"
    ax.set_title(f"Active trains, level {result.level}, {n_seeds} seeds ({what}; 95% bootstrap CI)")
    ax.set_xlabel("timestep")
    ax.set_ylabel("active trains")
    ax.set_ylim(0, n * 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def write_curves_csv(result: SpeedImpact, path: Path | str) -> Path:
    """One row per (profile, timestep): mean, CI low, CI high of the active count."""
    import csv

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["profile", "t", "mean", "lo", "hi"])
        for profile, r in result.results.items():
            mean, lo, hi = r.curve()
            for t in range(mean.size):
                w.writerow([profile, t, round(float(mean[t]), 4), round(float(lo[t]), 4), round(float(hi[t]), 4)])
    return path
