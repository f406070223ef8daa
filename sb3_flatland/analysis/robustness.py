"""Robustness of a controller to actions that are not its own: success, deadlocks and cancellations against the
probability ``epsilon`` of a foreign answer (:mod:`sb3_flatland.controllers.perturbed`).

:func:`robustness_specs` names one perturbed controller per (controller, epsilon[, kind]); the shared evaluator
runs them (resumable: the records file keeps every finished episode); :func:`robustness_summary` reads the
records back into one row per (controller, kinds, level, epsilon) with 95% bootstrap CIs, and
:func:`plot_robustness` draws each metric against epsilon.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from sb3_flatland.controllers.perturbed import KINDS, LAYERS, MODES
from sb3_flatland.registry import make_controller
from sb3_flatland.errors import PerturbationError
from sb3_flatland.reporting import summarize

#: The metrics of the robustness table and figure.
METRICS = ("success_rate", "deadlock_rate", "cancelled_rate")
ALL = "all"


def robustness_specs(controllers: Sequence[str], epsilons: Sequence[float], mode: str = "flip", layers: str = "both",
                     by_kind: bool | Sequence[float] = False) -> list[dict]:
    """One entry per perturbed controller to evaluate: ``{"spec", "controller", "epsilon", "kinds"}``.

    ``epsilon`` 0 is the controller itself (no draw can replace an answer). With ``by_kind`` True, every epsilon
    > 0 also gets one spec per replacement kind (only replacements of that kind); with a list of epsilons, only
    those do.

    :raises PerturbationError: for an epsilon outside [0, 1], an unknown mode or layers.
    """
    if mode not in MODES:
        raise PerturbationError(f"unknown mode {mode!r}; known: {', '.join(MODES)}")
    if layers not in LAYERS:
        raise PerturbationError(f"unknown layers {layers!r}; known: {', '.join(LAYERS)}")
    bad = [e for e in epsilons if not 0.0 <= float(e) <= 1.0]
    if bad:
        raise PerturbationError(f"epsilon {bad[0]} must be a probability in [0, 1]")
    split = (lambda e: e > 0) if by_kind is True else (lambda e: e > 0 and any(abs(e - b) < 1e-12 for b in by_kind or ()))
    out = []
    for c in controllers:
        for eps in epsilons:
            kinds = [ALL] + (list(KINDS) if split(float(eps)) else [])
            for k in kinds:
                spec = c if eps == 0 else (f"perturbed({eps:g},{mode},{layers}):{c}" if k == ALL
                                           else f"perturbed({eps:g},{mode},{layers},{k}):{c}")
                out.append({"spec": spec, "controller": c, "epsilon": float(eps), "kinds": k})
    if any(e > 0 for e in epsilons):
        for c in controllers:
            # A base that cannot be perturbed (or does not exist) fails here, once, before any episode runs.
            make_controller(f"perturbed(0,{mode},{layers}):{c}")
    return out


def robustness_summary(rows: Sequence[dict], specs: Sequence[dict]) -> list[dict]:
    """Rows of :func:`~sb3_flatland.reporting.summarize` for the records ``rows`` of ``specs``, each with its
    ``controller``, ``kinds`` and ``epsilon``, ordered by controller, kinds, level and epsilon."""
    meta = {s["spec"]: s for s in specs}
    summary = summarize([r for r in rows if r["controller"] in meta], METRICS)
    for s in summary:
        m = meta[s["controller"]]
        s.update(spec=s["controller"], controller=m["controller"], kinds=m["kinds"], epsilon=m["epsilon"])
    order = {s["spec"]: i for i, s in enumerate(specs)}
    return sorted(summary, key=lambda s: (s["controller"], s["kinds"] != ALL, s["kinds"], str(s["level"]), order[s["spec"]]))


def robustness_table(summary: Sequence[dict]) -> str:
    """Markdown: one row per (controller, kinds, level, epsilon), the metrics with their CIs and the episodes."""
    lines = ["| controller | foreign answers | level | epsilon | episodes | success | deadlock | cancelled |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summary:
        cells = [f"{s[f'{m}_mean']:.3f} [{s[f'{m}_lo']:.2f}, {s[f'{m}_hi']:.2f}]" for m in METRICS]
        lines.append(f"| {s['controller']} | {s['kinds']} | {s['level']} | {s['epsilon']:g} | {s['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_robustness(summary: Sequence[dict], path: Path | str, title: str = "") -> Path:
    """Success, deadlock and cancelled rate against epsilon: one panel per metric, one line per (controller,
    level) over all replacement kinds, with 95% CI bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_flatland.reporting import save_figure

    fig, axes = plt.subplots(1, len(METRICS), figsize=(5 * len(METRICS), 3.8))
    lines = sorted({(s["controller"], str(s["level"])) for s in summary if s["kinds"] == ALL})
    for ax, m in zip(axes, METRICS):
        for ctrl, level in lines:
            pts = sorted((s["epsilon"], s) for s in summary if s["kinds"] == ALL and s["controller"] == ctrl
                         and str(s["level"]) == level and not math.isnan(s[f"{m}_mean"]))
            xs = [e for e, _ in pts]
            (line,) = ax.plot(xs, [s[f"{m}_mean"] for _, s in pts], marker="o", ms=4, label=f"{ctrl}, level {level}")
            ax.fill_between(xs, [s[f"{m}_lo"] for _, s in pts], [s[f"{m}_hi"] for _, s in pts], color=line.get_color(),
                            alpha=0.15, linewidth=0)
        ax.set_xlabel("epsilon (P of a foreign answer)")
        ax.set_title(m.replace("_rate", ""))
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
