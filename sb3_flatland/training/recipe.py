"""A recipe: stages of the imitation loop run in order, each starting from the models of the stages before it.

``zoo_configs/bc.yml`` names recipes under its ``recipes`` key, each an ordered list of its sections::

    recipes:
      paper: [paper_mapf_small, paper_mapf_medium, paper_mapf_target, paper_mads_bc, paper_mads_mcts]

In a stage's ``init`` and ``drivers``, ``@STAGE`` stands for the best model of that layer of an earlier stage
(``{init: {routing: "@paper_mapf_small"}}``), so a curriculum hands its models on and a frozen layer is named
by the stage that trained it. A stage with ``until`` stops as soon as one of its iterations validates above it
(the paper's "success > 50% at 15 trains on 30x30 with 3 cities"), else after its iterations.

A run folder (``logs/bc/{recipe}_{N}/``) holds one :func:`~sb3_flatland.training.dagger.run_dagger` folder
per stage and ``curve.csv`` / ``curve.md`` / ``curve.png``: every stage's validation curve in order. Stages,
their iterations and their episodes resume where they stopped.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

from sb3_flatland.training.curves import iteration_label, write_iteration_curve
from sb3_flatland.training.dagger import CURVE_FIELDS, DaggerConfig, DaggerConfigError, run_dagger

#: Prefix of a reference to an earlier stage's model in ``init`` / ``drivers``.
STAGE_REF = "@"
RECIPES_KEY = "recipes"


def recipe_stages(data: dict, recipe: str) -> list[tuple[str, dict]]:
    """The ``(stage name, section)`` list of ``recipe`` in a parsed ``bc.yml``, checked before anything runs.

    :raises DaggerConfigError: for an unknown recipe or section, a reference to a stage that does not come
        earlier, or a section that is not valid (named).
    """
    recipes = data.get(RECIPES_KEY) or {}
    if recipe not in recipes:
        raise DaggerConfigError(f"unknown recipe {recipe!r}; known: {', '.join(recipes) or 'none'}")
    stages = []
    for name in recipes[recipe]:
        if name not in data or name == RECIPES_KEY:
            raise DaggerConfigError(f"recipe {recipe!r}: no section {name!r}")
        section = dict(data[name])
        earlier = [s for s, _ in stages]
        for key in ("init", "drivers"):
            for layer, spec in (section.get(key) or {}).items():
                if str(spec).startswith(STAGE_REF) and str(spec)[1:] not in earlier:
                    raise DaggerConfigError(f"recipe {recipe!r}, [{name}]: {key}.{layer}={spec!r} names no earlier stage "
                                            f"(earlier: {', '.join(earlier) or 'none'})")
        DaggerConfig.from_section(_placeholders(section), name)  # every other error, before the first stage runs
        stages.append((name, section))
    return stages


def _placeholders(section: dict) -> dict:
    """``section`` checkable before its references exist: referenced inits dropped, referenced drivers replaced
    by the layer's heuristic."""
    from sb3_flatland.training.dagger import BOOTSTRAP_STUDENT

    out = dict(section)
    out["init"] = {k: v for k, v in (section.get("init") or {}).items() if not str(v).startswith(STAGE_REF)}
    out["drivers"] = {k: (BOOTSTRAP_STUDENT[k] if str(v).startswith(STAGE_REF) else v)
                      for k, v in (section.get("drivers") or {}).items()}
    return out


def resolve_stage_refs(section: dict, run_dir: Path) -> dict:
    """``section`` with every ``@STAGE`` of ``init`` / ``drivers`` replaced by ``run_dir/STAGE/LAYER.zip``."""
    out = dict(section)
    for key in ("init", "drivers"):
        out[key] = {layer: (str(run_dir / str(spec)[1:] / f"{layer}.zip") if str(spec).startswith(STAGE_REF) else spec)
                    for layer, spec in (section.get(key) or {}).items()}
    return out


def run_recipe(run_dir: Path | str, stages: list[tuple[str, dict]], workers: int = 1, progress: bool = True,
               log: Callable[[str], None] = print, backend: str = "local", address: Optional[str] = None) -> list[dict]:
    """Run (or resume) every stage in order in ``run_dir``; return all curve rows, each with its ``stage``.

    :param backend, address: where the stages' collection and validation episodes run (see
        :func:`~sb3_flatland.training.dagger.run_dagger`).
    """
    run_dir = Path(run_dir)
    rows: list[dict] = []
    for name, section in stages:
        stage_dir = run_dir / name
        stage_dir.mkdir(parents=True, exist_ok=True)
        cfg = DaggerConfig.from_section(resolve_stage_refs(section, run_dir), name)
        log(f"stage {name}: {', '.join(cfg.learn)} by {cfg.expert}")
        stage_rows = run_dagger(stage_dir, cfg, workers=workers, progress=progress, log=lambda m, n=name: log(f"[{n}] {m}"),
                                backend=backend, address=address)
        rows += [{"stage": name, **r} for r in stage_rows]
        _write_curve(run_dir, rows)
    return rows


def last_stage_of(stages: list[tuple[str, dict]], layer: str) -> str | None:
    """The last stage that trains ``layer`` (whose best model is the recipe's)."""
    found = [name for name, section in stages if layer in (section.get("learn") or [])]
    return found[-1] if found else None


def _write_curve(run_dir: Path, rows: list[dict]) -> None:
    write_iteration_curve(
        run_dir, rows, ["stage", *CURVE_FIELDS],
        [("stage", lambda r: r["stage"]), ("iteration", iteration_label),
         ("decisions (new / total)", lambda r: f"{r['decisions_new']} / {r['decisions_total']}"),
         ("collect s", lambda r: r["collect_s"]), ("BC s", lambda r: r["bc_s"]), ("validate s", lambda r: r["validate_s"]),
         ("success", lambda r: f"{float(r['val_success']):.3f}"), ("deadlocks", lambda r: f"{float(r['val_deadlock']):.3f}"),
         ("revision", lambda r: r.get("git_rev", ""))],
        lambda n, wall: f"# Recipe: validation success per stage and iteration\n\n{n} rows, {wall:.0f} s wall time in all. "
        "Each stage validates on its own validation levels (seeds 900+, never the test seeds 0-49), so rates of "
        "different stages are not comparable.\n\n", "\n", _plot)


def _plot(path: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_flatland.reporting import save_figure

    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = 0
    for stage in dict.fromkeys(r["stage"] for r in rows):
        part = [r for r in rows if r["stage"] == stage]
        xs = list(range(x, x + len(part)))
        ax.plot(xs, [float(r["val_success"]) for r in part], "-o", label=stage)
        x += len(part)
    ax.set_xlabel("stage iteration (in recipe order)")
    ax.set_ylabel("validation success (stage's levels)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
