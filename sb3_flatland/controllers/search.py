"""``mcts(SIMS,DEPTH):SPEC``: the MCTS planner used online, searching every decision of a base controller.

Every pending decision with a choice is searched, one after the other (each search sees the choices made
before it in the same timestep), by :class:`~sb3_flatland.training.mcts.MCTSPlanner` with the
base controller ``SPEC`` (e.g. ``maze``, or ``DISPATCHER+ROUTER`` of learned models) as the prior and as the
policy of every train outside the tree; decisions with a single allowed action take it. ``mcts:SPEC`` uses the
default budget (16 simulations, depth 20 timesteps).
"""

from __future__ import annotations

import re
from typing import Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller, FlatlandController
from sb3_flatland.errors import UnknownNameError
from sb3_flatland.sim.decisions import Decision
from sb3_flatland.sim.simulator import Simulator

_SPEC = re.compile(r"^mcts(?:\((-?\d+),(-?\d+)\))?:(.+)$")
DEFAULT_SIMULATIONS, DEFAULT_DEPTH = 16, 20


class MCTSController(Controller):
    """Search every pending decision with a choice (see the module docstring).

    :param base: the prior and roll-out policy (a decision-level controller of both layers).
    :param n_simulations: simulations per decision; ``depth``: timesteps below the root.
    """

    def __init__(self, base: Controller, n_simulations: int = DEFAULT_SIMULATIONS, depth: int = DEFAULT_DEPTH,
                 name: str | None = None) -> None:
        from sb3_flatland.training.mcts import MCTSConfig, MCTSPlanner

        if isinstance(base, FlatlandController):
            raise TypeError(f"{base!r} acts on Flatland actions; MCTS needs a decision-level base controller")
        self.base = base
        self.planner = MCTSPlanner(base, MCTSConfig(n_simulations=n_simulations, depth=depth))
        self.name = name or f"mcts({n_simulations},{depth}):{base.name}"

    def reset(self, sim: Simulator) -> None:
        self.base.reset(sim)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        out: dict[int, int] = {}
        for d in decisions:  # one after the other, each search seeing the choices made before it
            out[d.handle] = int(np.flatnonzero(d.mask)[0]) if d.mask.sum() == 1 else self.planner.search(sim, d, out).action
        return out


def is_mcts_spec(name: str) -> bool:
    return _SPEC.match(name) is not None


def mcts_controller(name: str) -> MCTSController:
    """Build ``mcts(SIMS,DEPTH):SPEC`` or ``mcts:SPEC``.

    :raises UnknownNameError: for a malformed spec; :class:`MCTSConfigError` for a budget or depth <= 0.
    """
    from sb3_flatland.controllers import make_controller

    m = _SPEC.match(name)
    if m is None:
        raise UnknownNameError(f"{name!r} is not an MCTS spec: use mcts(SIMULATIONS,DEPTH):CONTROLLER or mcts:CONTROLLER")
    sims = int(m.group(1)) if m.group(1) is not None else DEFAULT_SIMULATIONS
    depth = int(m.group(2)) if m.group(2) is not None else DEFAULT_DEPTH
    from sb3_flatland.training.mcts import MCTSConfig

    MCTSConfig(n_simulations=sims, depth=depth)  # a bad budget fails before the base is loaded
    return MCTSController(make_controller(m.group(3)), sims, depth, name=name)
