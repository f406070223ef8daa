"""Imitation warm start of a PPO run: clone an expert into the run's own network before PPO starts.

``scripts/train_sb3.py --init EXPERT`` (an expert name of :func:`~sb3_flatland.registry.expert_names`
instead of a model file) runs the imitation loop (:mod:`sb3_flatland.training.dagger`) for the view's layer on
the run's level, behind the run's partner, into ``RUN_DIR/warm_start/``, and PPO starts from the clone. The
clone has the network of the run's config, so its weights load as they are. A fresh PPO policy explores from
random answers; a clone starts where the expert's answers are, and PPO has to improve from there.

The settings are the ``warm_start`` mapping of the view's section of the PPO config::

    warm_start: {episodes: 80, iterations: 1, beta: [1.0], validation_seeds: 10,
                 bc: {epochs: 30, batch_size: 256, learning_rate: 1.0e-3, class_weight: none}}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import yaml

from sb3_flatland.training.dagger import DaggerConfig, DaggerConfigError, run_dagger
from sb3_flatland.registry import expert_names
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.views import LAYER_VIEWS, layer_view

#: The layer a view trains, and the other one (driven by the run's partner).
VIEW_LAYERS = {v.name: (v.name, layer_view(v.partner_kind).name) for v in LAYER_VIEWS.values()}
#: Keys of a ``warm_start`` mapping.
WARM_START_KEYS = {"episodes", "iterations", "beta", "bc", "validation_seeds", "only_arrived"}
#: Seeds of the warm start's episodes: seed_start + 1000 * iteration + episode, apart from every other stream
#: (test 0-49, validation 900+, PPO training 1000+ by the views' own seeding, imitation 10000+).
WARM_START_SEEDS = 50_000


def is_expert(name: Optional[str]) -> bool:
    """Whether ``--init`` names an expert (rather than a model file)."""
    return name in expert_names()


def warm_start_section(view: str, level: Any, partner: str, expert: str, options: SimOptions, network: dict,
                       settings: Optional[dict], mapf_layout: str = "paper") -> dict:
    """The imitation loop that makes the starting policy of a ``view`` run, as a section of ``zoo_configs/bc.yml``
    (checked: a section the loop would refuse raises here).

    :param view: ``routing`` or ``dispatch``.
    :param level: the run's level (the loop collects and validates there).
    :param partner: the run's partner, which drives the other layer while collecting.
    :param expert: the expert that labels (and, in iteration 0, carries out) the view's decisions.
    :param options: the run's simulator options (decision set, shield): the loop collects and validates under them.
    :param network: ``{"policy": ..., "policy_kwargs": ...}`` of the run's config, so the clone loads into PPO.
    :param settings: the config's ``warm_start`` mapping (see the module docstring); None: the defaults.
    :raises DaggerConfigError: for the monolithic view, an unknown key, or settings the loop refuses.
    """
    if view not in VIEW_LAYERS:
        raise DaggerConfigError(f"--init {expert!r}: the {view} view has no imitation warm start "
                                f"(an expert answers dispatch or routing decisions; the views: {', '.join(VIEW_LAYERS)})")
    s = dict(settings or {})
    unknown = sorted(set(s) - WARM_START_KEYS)
    if unknown:
        raise DaggerConfigError(f"warm_start: unknown key(s) {', '.join(map(repr, unknown))}; known: {', '.join(sorted(WARM_START_KEYS))}")
    layer, other = VIEW_LAYERS[view]
    section = {
        "learn": [layer],
        "drivers": {other: partner},
        "expert": expert,
        **options.as_dict(),
        "mapf_layout": mapf_layout,
        "levels": [level],
        "episodes_per_level": int(s.get("episodes", 40)),
        "iterations": int(s.get("iterations", 1)),
        "beta": list(s.get("beta", [1.0])),
        "only_arrived": bool(s.get("only_arrived", False)),
        "seed_start": WARM_START_SEEDS,
        "networks": {layer: network},
        "bc": s.get("bc"),
        "validation": {"levels": [level], "seeds": int(s.get("validation_seeds", 10))},
    }
    if section["bc"] is None:
        del section["bc"]
    DaggerConfig.from_section(section, "warm_start")
    return section


def warm_start(run_dir: Path | str, section: dict, workers: int = 1, progress: bool = True) -> Path:
    """Run (or resume) the loop of ``section`` (of :func:`warm_start_section`) in ``run_dir/warm_start`` and return
    the path of its best clone. The folder is a run folder of ``scripts/train_bc.py`` (``config.yml`` included)."""
    folder = Path(run_dir) / "warm_start"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.yml").write_text(yaml.safe_dump({"view": "warm_start", "section": section}, sort_keys=False))
    cfg = DaggerConfig.from_section(section, "warm_start")
    run_dagger(folder, cfg, workers=workers, progress=progress)
    return folder / f"{cfg.learn[0]}.zip"
