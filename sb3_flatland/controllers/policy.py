"""Trained SB3 models as controllers.

:class:`PolicyController` answers every pending decision of its layer at a timestep with one
batched forward pass of the model, building exactly the observations the view it was trained on
builds, with the same masks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.plan_beside import PlanBeside
from sb3_flatland.errors import PartnerModelError, PlanLayoutError
from sb3_flatland.observations.mapf import PLAN_LAYOUT, mapf_space
from sb3_flatland.sim.decisions import Decision
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.views import ViewSpec, get_view, view_of_space

def load_model(path: str | Path, device: str = "cpu"):
    """Load a MaskablePPO or PPO model saved by SB3 (the algorithm is read from the file).

    :raises PartnerModelError: if the file is missing or not an SB3 model.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.save_util import load_from_zip_file

    from sb3_contrib import MaskablePPO

    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.is_file():
        raise PartnerModelError(f"model file {str(path)!r} does not exist")
    try:
        data, _, _ = load_from_zip_file(path, device=device, load_data=True)
    except Exception as exc:  # SB3 raises several kinds for non-model files
        raise PartnerModelError(f"{str(path)!r} is not a Stable-Baselines3 model: {exc}") from exc
    policy_class = data.get("policy_class") if data else None
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    maskable = policy_class is not None and (
        (isinstance(policy_class, type) and issubclass(policy_class, MaskableActorCriticPolicy))
        or "Maskable" in getattr(policy_class, "__name__", str(policy_class)))
    algo = MaskablePPO if maskable else PPO
    return algo.load(path, device=device)


def _masked_softmax(logits: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """float64 ``[m, A]``: the softmax of ``logits`` over the allowed actions of bool ``masks`` (zero elsewhere)."""
    z = np.where(masks, logits.astype(np.float64), -np.inf)
    p = np.exp(z - z.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


class PolicyController(Controller):
    """A trained SB3 model deciding for every pending train of its view, in one batched pass.

    :param model: a (Maskable)PPO model trained on the dispatch, routing, monolithic or timestep view.
    :param deterministic: take the most likely allowed action (True) or sample.
    :param name: label in result files.
    :param kinds: the decision kinds it answers; a model of a view that decides both layers (monolithic, timestep)
        may be restricted to one, to pair it with a heuristic for the other (the ablation).
    """

    def __init__(self, model: Any, deterministic: bool = True, name: Optional[str] = None,
                 kinds: Optional[frozenset] = None) -> None:
        spec = view_of_space(model.observation_space)
        if spec is None:
            raise PartnerModelError(f"the model's observation space {model.observation_space} belongs to no view of sb3_flatland")
        self.model = model
        model.policy.set_training_mode(False)  # inference only (logits() runs the modules directly)
        #: The view the model was trained on (:data:`~sb3_flatland.views.VIEWS`).
        self.spec: ViewSpec = spec
        self.view = spec.name
        self.deterministic = deterministic
        self.kinds = spec.kinds
        if kinds is not None:
            if not frozenset(kinds) <= self.kinds:
                raise PartnerModelError(f"a model of the {spec.name} view cannot answer {sorted(k.name for k in kinds)} decisions")
            self.kinds = frozenset(kinds)
        self.name = name or f"{spec.name}_policy"
        from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

        self._maskable = isinstance(model.policy, MaskableActorCriticPolicy)
        from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR

        #: The MAPF layout the model was trained on (models saved before layouts existed: the paper's).
        self.mapf_layout = str(getattr(model, MAPF_LAYOUT_ATTR, "paper"))
        if spec.takes_mapf_layout and spec.layer is not None and model.observation_space.shape != mapf_space(self.mapf_layout).shape:
            raise PlanLayoutError(f"the model observes {model.observation_space.shape} but records the MAPF layout "
                                  f"{self.mapf_layout!r}, whose observations are {mapf_space(self.mapf_layout).shape}")
        from sb3_flatland.observations.conflict_graph import DEFAULT_HORIZON, GRAPH_HORIZON_ATTR

        #: The look-ahead of the conflict graph a timestep model was trained on.
        self.graph_horizon = int(getattr(model, GRAPH_HORIZON_ATTR, DEFAULT_HORIZON))
        self._builder = None
        self._rng = np.random.default_rng(0)  # sampling (deterministic=False) of the timestep view

    @classmethod
    def load(cls, path: str | Path, view: str | Sequence[str] | None = None, **kwargs) -> "PolicyController":
        """Load a saved model; with ``view`` (a view, or the views allowed) given, check that it belongs to it.

        :raises PartnerModelError: for a missing file, a non-model file, or a model of another view.
        """
        model = load_model(path)
        found = view_of_space(model.observation_space)
        if found is None:
            raise PartnerModelError(
                f"{str(path)!r} observes {model.observation_space}, which is no view of this version (dispatch: the MADS "
                "Dict, routing: Box (3, 53) or (4, 53) with the plan, monolithic: Box (66,), timestep: the conflict-graph Dict); a model saved by "
                "an older version must be retrained"
            )
        views = () if view is None else (view,) if isinstance(view, str) else tuple(view)
        if views and found.name not in {get_view(v).name for v in views}:
            raise PartnerModelError(f"{str(path)!r} is a model of the {found.name} view, not of the {' view or the '.join(views)} view")
        return cls(model, name=kwargs.pop("name", Path(path).stem), **kwargs)

    def reset(self, sim: Simulator) -> None:
        # A router of the plan layout reads the rescheduler's plan: a fresh one beside it each episode.
        self._builder = self.spec.observation(sim, self.model.observation_space, mapf_layout=self.mapf_layout,
                                              horizon=self.graph_horizon, plan=PlanBeside.for_layout(self.mapf_layout))

    @property
    def stateless(self) -> bool:
        # The argmax of a fixed model over observations of the current state (its observation caches are keyed
        # by that state); sampling is not, nor a router reading a planner that follows the episode.
        return self.deterministic and self.mapf_layout != PLAN_LAYOUT

    def masks(self, sim: Simulator, decisions: Sequence[Decision]) -> np.ndarray:
        """bool ``[len(decisions), n_actions]``: the masks the view would give (timestep: ``[1, n_slots * 3]``)."""
        if not self.spec.per_decision:
            from sb3_flatland.observations.conflict_graph import slot_masks

            return slot_masks(decisions, self.model.observation_space["nodes"].shape[0]).reshape(1, -1)
        if self.spec.flatland_actions:
            from sb3_flatland.sim.monolithic_actions import flatland_mask

            return np.stack([flatland_mask(sim, d) for d in decisions])
        return np.stack([d.mask for d in decisions])

    def predict(self, obs, masks: np.ndarray) -> np.ndarray:
        """int64 ``[m]``: the model's actions for a batch of observations of its view and their masks ``[m, A]``.

        A masked action (only an unmasked algorithm, PPO, can pick one) falls back to the first allowed action,
        as the view does.
        """
        if self.deterministic:  # the masked argmax of the logits, as SB3's deterministic predict, without its overhead
            logits = self.logits(obs)
            actions = np.argmax(np.where(masks, logits, -np.inf) if self._maskable else logits, axis=1)
        elif self._maskable:
            actions, _ = self.model.predict(obs, deterministic=False, action_masks=masks)
        else:
            actions, _ = self.model.predict(obs, deterministic=False)
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        bad = ~masks[np.arange(len(actions)), actions]
        if bad.any():
            actions[bad] = masks[bad].argmax(axis=1)
        return actions

    def probabilities(self, sim: Simulator, decisions: Sequence[Decision]) -> np.ndarray:
        """float64 ``[m, A]``: the policy's action probabilities for ``decisions``, zero on masked actions (the
        priors of a tree search)."""
        if self._builder is None or self._builder.sim is not sim:
            self.reset(sim)
        if not self.spec.per_decision:
            logits, masks = self._slot_logits(sim, decisions)
        else:
            masks = self.masks(sim, decisions)
            logits = self.logits(self._builder.batch(decisions))
        return _masked_softmax(logits, masks)

    def logits(self, obs) -> np.ndarray:
        """float32 ``[m, A]``: the policy head's unmasked action logits for a batch of observations of its view
        (one forward pass, no gradient)."""
        import torch
        from stable_baselines3.common.policies import BasePolicy

        policy = self.model.policy
        obs_t, _ = policy.obs_to_tensor(obs)
        with torch.no_grad():  # as the policies' get_distribution: the actor's features, latent and head
            features = BasePolicy.extract_features(policy, obs_t, policy.pi_features_extractor)
            logits = policy.action_net(policy.mlp_extractor.forward_actor(features))
        return logits.cpu().numpy()

    def _slot_logits(self, sim: Simulator, decisions: Sequence[Decision]) -> tuple[np.ndarray, np.ndarray]:
        """Timestep view: (logits, masks) ``[len(decisions), 3]`` of the decisions' slots, from one forward pass over
        the whole timestep's graph. A model restricted to one layer still sees the other layer's pending trains as
        trains without a decision."""
        from sb3_flatland.observations.conflict_graph import N_SLOT_ACTIONS

        handles = np.array([d.handle for d in decisions], dtype=np.int64)
        masks = self.masks(sim, decisions).reshape(-1, N_SLOT_ACTIONS)[handles]
        logits = self.logits(self._builder.batch(decisions)).reshape(-1, N_SLOT_ACTIONS)[handles]
        return logits, masks

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        if not decisions:
            return {}
        if self._builder is None or self._builder.sim is not sim:
            self.reset(sim)
        if not self.spec.per_decision:
            logits, masks = self._slot_logits(sim, decisions)
            if self.deterministic:
                actions = np.argmax(np.where(masks, logits, -np.inf), axis=1)
            else:
                actions = np.array([self._rng.choice(masks.shape[1], p=row) for row in _masked_softmax(logits, masks)])
            return {d.handle: int(a) for d, a in zip(decisions, actions)}
        masks = self.masks(sim, decisions)
        # A decision with one allowed action needs no observation and no forward pass (e.g. a waiting train the
        # dispatch guard holds back): the answer is the same, and building observations is most of the cost.
        free = np.flatnonzero(masks.sum(axis=1) > 1)
        actions = masks.argmax(axis=1)
        if free.size:
            actions[free] = self.predict(self._builder.batch([decisions[i] for i in free]), masks[free])
        actions = actions.tolist()
        if not self.spec.flatland_actions:
            return {d.handle: int(a) for d, a in zip(decisions, actions)}
        from sb3_flatland.sim.monolithic_actions import to_decision_action

        return {d.handle: int(to_decision_action(sim, d, a)) for d, a in zip(decisions, actions)}
