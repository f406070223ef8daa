"""``maze_paper``: the paper's Maze-Flatland agent, a learned MADS dispatcher and a learned MAPF router.

Both policies were trained by behavioural cloning and DAgger of the ``pp_decisions`` expert on the paper's
observations (``scripts/train_bc.py``, ``zoo_configs/bc.yml``; ``make maze_paper``); the checkpoints are package
data, ``maze_paper_dispatch`` and ``maze_paper_routing`` of :data:`sb3_flatland.models.SHIPPED_MODELS` (their training
reports: ``results/maze/``). The paper's
evaluation gives every train its own copy of the two policies. Copies of one network with the same weights
answer exactly as the one network does, so one batched forward pass per layer and timestep answers every
pending train (deterministic, the most likely allowed action).
"""

from __future__ import annotations

from pathlib import Path

from sb3_flatland.controllers.base import HierarchicalController
from sb3_flatland.controllers.policy import PolicyController
from sb3_flatland.models import model_path


def maze_paper_controller(dispatch: Path | str | None = None, routing: Path | str | None = None,
                          name: str = "maze_paper") -> HierarchicalController:
    """The learned dispatcher and router (the shipped checkpoints unless other paths are given).

    :raises PartnerModelError: for a missing checkpoint or one of the wrong view.
    """
    from sb3_flatland.controllers.guarded import DISPATCH_GUARD_ATTR, GuardedDispatcher

    d = PolicyController.load(dispatch or model_path("maze_paper_dispatch"), view="dispatch", name="maze_dispatch")
    r = PolicyController.load(routing or model_path("maze_paper_routing"), view="routing", name="maze_routing")
    # A dispatcher trained within the conflict-aware guard runs within it (its model says so).
    dispatcher = GuardedDispatcher(d) if getattr(d.model, DISPATCH_GUARD_ATTR, False) else d
    return HierarchicalController(dispatcher, r, name=name)
