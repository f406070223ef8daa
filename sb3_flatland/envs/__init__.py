"""Gymnasium views over the shared simulator, registered as ``sb3_flatland/{Dispatch,Routing,Monolithic,Timestep}-v0``,
and the PettingZoo parallel env over all trains (:class:`TrainsParallelEnv`)."""

from __future__ import annotations

from sb3_flatland.envs.base import TRAIN_SEED_RANGE, DecisionView
from sb3_flatland.envs.dispatch import DispatchView
from sb3_flatland.envs.monolithic import MonolithicView
from sb3_flatland.envs.multi_agent import TrainsParallelEnv
from sb3_flatland.sim.rewards import GlobalReward, RewardConfig
from sb3_flatland.envs.routing import RoutingView
from sb3_flatland.envs.timestep import TimestepView
from sb3_flatland.views import VIEWS

#: View name -> env class (the ``--view`` of ``scripts/train_sb3.py``), as :data:`sb3_flatland.views.VIEWS` names them.
VIEW_CLASSES = {name: spec.env_class() for name, spec in VIEWS.items()}

__all__ = ["TRAIN_SEED_RANGE", "VIEW_CLASSES", "DecisionView", "DispatchView", "GlobalReward", "MonolithicView", "RewardConfig", "RoutingView", "TimestepView", "TrainsParallelEnv"]
