"""What a study searches: the targets, their search spaces, and how a trial's parameters become a network.

Targets:

- ``mads`` / ``mapf``: the MADS (dispatch) and MAPF (routing) networks trained by behavioural cloning, searched
  over activation {tanh, relu} x hidden width (the paper selects MADS Tanh and MAPF ReLU by such a grid, with
  widths 128 and 512);
- ``routing-ppo`` / ``dispatch-ppo`` / ``monolithic-ppo``: MaskablePPO hyper-parameters of one view.
"""

from __future__ import annotations

import json
from typing import Any, Optional

from sb3_flatland.errors import Sb3FlatlandError

TARGETS = ("mads", "mapf", "routing-ppo", "dispatch-ppo", "monolithic-ppo")
SAMPLERS = ("grid", "tpe", "random")
ACTIVATIONS = ("tanh", "relu")
#: Hidden widths of the grid; each list holds the paper's width (MADS 128, MAPF 512).
WIDTHS = {"mads": (64, 128, 256), "mapf": (128, 256, 512)}
#: The view whose policy a target trains.
TARGET_VIEW = {"mads": "dispatch", "mapf": "routing", "routing-ppo": "routing", "dispatch-ppo": "dispatch",
               "monolithic-ppo": "monolithic"}


class TuneError(Sb3FlatlandError, ValueError):
    """A study that cannot be run: unknown target or sampler, unreachable storage, a clashing study."""


def check(target: str, sampler: str) -> None:
    """:raises TuneError: for an unknown target or sampler, or the grid sampler on a PPO target (no grid)."""
    if target not in TARGETS:
        raise TuneError(f"unknown target {target!r}; known: {', '.join(TARGETS)}")
    if sampler not in SAMPLERS:
        raise TuneError(f"unknown sampler {sampler!r}; known: {', '.join(SAMPLERS)}")
    if sampler == "grid" and target not in WIDTHS:
        raise TuneError(f"the grid sampler searches activation x width of mads and mapf; {target!r} needs tpe or random")


def is_bc(target: str) -> bool:
    return target in WIDTHS


def grid_space(target: str, repeats: int = 1) -> dict[str, list]:
    """The activation x width grid of a BC target (Optuna ``GridSampler`` search space), each cell ``repeats``
    times under the network seeds ``0 .. repeats - 1`` (parameter ``seed``), to see the spread between seeds."""
    return {"activation": list(ACTIVATIONS), "width": list(WIDTHS[target]), "seed": list(range(repeats))}


#: The MaskablePPO search space: a list is a categorical choice; ``(low, high, log)`` a float range (log scale if
#: ``log``); ``(low, high)`` of ints an int range. ``width`` is the hidden width of a two-layer ``net_arch``.
PPO_SPACE: dict[str, Any] = {
    "learning_rate": (1e-5, 3e-3, True),
    "n_steps": [128, 256, 512, 1024],
    "batch_size": [32, 64, 128, 256],
    "gamma": [0.95, 0.98, 0.99, 0.995, 1.0],
    "gae_lambda": (0.8, 1.0, False),
    "clip_range": (0.1, 0.4, False),
    "ent_coef": (1e-5, 0.05, True),
    "n_epochs": (3, 15),
    "width": [64, 128, 256],
}


def suggest(trial: Any, target: str, repeats: int = 1) -> dict:
    """The trial's parameters (``trial`` an ``optuna.Trial``; ``repeats``: seeds per BC cell, see :func:`grid_space`)."""
    if is_bc(target):
        return {name: trial.suggest_categorical(name, values) for name, values in grid_space(target, repeats).items()}
    params = {}
    for name, dom in PPO_SPACE.items():
        if isinstance(dom, list):
            params[name] = trial.suggest_categorical(name, dom)
        elif len(dom) == 2:
            params[name] = trial.suggest_int(name, *dom)
        else:
            params[name] = trial.suggest_float(name, dom[0], dom[1], log=dom[2])
    return params


def signature(target: str, sampler: str, settings: Optional[dict] = None, repeats: int = 1) -> str:
    """A JSON description of the search (target, sampler, space and the trials' ``settings``: level, dataset,
    budget, validation seeds), stored with the study: a study of the same name resumes only with the same
    signature, so its trials stay comparable."""
    described = {"target": target, "sampler": sampler, "space": grid_space(target, repeats) if is_bc(target) else PPO_SPACE}
    if settings:
        described["settings"] = settings
    return json.dumps(described, sort_keys=True)


def config_params(target: str, section: dict) -> dict:
    """The values of a ``maskable_ppo.yml`` view ``section`` for a PPO target's searched keys, where the section
    sets them inside the search space (``width``: a ``net_arch`` of two equal widths), to enqueue as a study's
    first trial: the study then measures the shipped configuration under its own budget beside what it finds."""
    if is_bc(target):
        return {}
    values = {k: section[k] for k in PPO_SPACE if k in section}
    arch = (section.get("policy_kwargs") or {}).get("net_arch")
    if isinstance(arch, list) and len(arch) == 2 and arch[0] == arch[1]:
        values["width"] = arch[0]
    out = {}
    for name, v in values.items():
        dom = PPO_SPACE[name]
        if isinstance(dom, list):
            if v in dom:
                out[name] = v
        elif dom[0] <= float(v) <= dom[1]:
            out[name] = int(v) if len(dom) == 2 else float(v)
    return out


def bc_network(target: str, activation: str, width: int) -> dict:
    """``{policy, policy_kwargs}`` of a BC target's network at ``activation`` and hidden ``width``: MAPF an MLP
    ``[width, width]``; MADS the MADS extractor ``net_arch [width, width // 2]`` (embedding ``width // 2``)
    with a ``[width // 2]`` head."""
    if target == "mapf":
        return {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": [width, width], "activation_fn": activation}}
    half = max(width // 2, 8)
    return {"policy": "MultiInputPolicy", "policy_kwargs": {
        "features_extractor": "mads",
        "features_extractor_kwargs": {"embed_dim": half, "net_arch": [width, half], "activation": activation},
        "net_arch": [half]}}


def ppo_kwargs(params: dict) -> dict:
    """MaskablePPO keyword arguments of a PPO trial (``width`` becomes a two-layer ``net_arch``)."""
    kw = {k: v for k, v in params.items() if k != "width"}
    kw["batch_size"] = min(int(kw["batch_size"]), int(kw["n_steps"]))
    kw["policy_kwargs"] = {"net_arch": [int(params["width"])] * 2}
    return kw


def config_block(target: str, params: dict) -> dict:
    """A trial's parameters as the keys of a ``zoo_configs`` section: BC targets the ``networks`` entry of a
    ``bc.yml`` stage, PPO targets the hyper-parameters of a ``maskable_ppo.yml`` view section."""
    if is_bc(target):
        return {"networks": {TARGET_VIEW[target]: bc_network(target, str(params["activation"]), int(params["width"]))}}
    return ppo_kwargs(params)
