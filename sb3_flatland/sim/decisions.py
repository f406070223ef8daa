"""The two decision layers: what a pending decision is and the actions it admits.

- Dispatch (MADS) decisions are asked of trains still off the map: :class:`DispatchAction`.
- Routing (MAPF) decisions are asked of trains on the map in a state of the simulator's decision set
  (:mod:`sb3_flatland.sim.decision_sets`): at a decision point (a branch choice) or, by default, at a holding
  decision before a junction (Planned or Stop; Deviate masked): :class:`RoutingAction`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class DecisionKind(enum.IntEnum):
    """Which layer a decision belongs to."""

    DISPATCH = 0
    ROUTING = 1


class DispatchAction(enum.IntEnum):
    """Actions of an off-map train: enter the map now, or wait one timestep."""

    DISPATCH = 0
    WAIT = 1


class RoutingAction(enum.IntEnum):
    """Actions of an on-map train at a routing decision.

    PLANNED follows the planned (shortest) path; DEVIATE takes the alternative branch and replans the
    shortest path from there (other trains ignored; only at a decision point); STOP holds the train in its
    cell for one timestep.
    """

    PLANNED = 0
    DEVIATE = 1
    STOP = 2


N_ACTIONS = {DecisionKind.DISPATCH: len(DispatchAction), DecisionKind.ROUTING: len(RoutingAction)}


@dataclass(frozen=True)
class Decision:
    """One pending decision of one train at the current timestep.

    :param handle: train index.
    :param kind: dispatch or routing.
    :param mask: bool array ``[2]`` (dispatch) or ``[3]`` (routing); True where the action is allowed.
    """

    handle: int
    kind: DecisionKind
    mask: np.ndarray

    def allowed(self) -> list[int]:
        """Indices of the allowed actions."""
        return [int(i) for i in np.flatnonzero(self.mask)]

    def or_hold(self, action: int) -> int:
        """``action`` if the mask allows it, else the hold of its kind (Wait, Stop), which is never masked: how a
        controller with a fixed preference answers under the shield."""
        return int(action) if self.mask[action] else HOLD[self.kind]


#: The action of each kind that keeps a train where it is; no mask ever removes it.
HOLD = {DecisionKind.DISPATCH: int(DispatchAction.WAIT), DecisionKind.ROUTING: int(RoutingAction.STOP)}
