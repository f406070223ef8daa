"""The forecast rule: a heuristic that times each train by the forecast, as the planner times it by its plan.

At each decision the train asks :class:`~sb3_flatland.planning.forecast_wait.ForecastWait` for its earliest
conflict-free path around the other trains' forecast (every on-map train projected along its route, unhindered) and
follows its first step: a waiting train is released when that path enters the map now, a train at a hold moves when
the path moves it now (through the exit the path takes: Planned or Deviate) and stops while the path waits. A train
moved this way holds its path for the trains asked after it in the same timestep (trains on the map first, then
those waiting to depart, each in handle order), so two trains asked together do not both take one track. A train
with no conflict-free path by T_max waits off the map, or runs on along its route on the map.

It is the baseline a student with the forecast must beat: the forecast's timing, read by a rule.
"""

from __future__ import annotations

from typing import Iterable, Optional, Sequence

from sb3_flatland.controllers.base import Controller
from sb3_flatland.planning.forecast_wait import ForecastWait
from sb3_flatland.sim.decisions import HOLD, Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator


class ForecastRuleController(Controller):
    """Answers decisions by each train's earliest conflict-free path around the forecast (module docstring).

    :param kinds: the decision kinds it answers (both by default; one, to serve as a dispatcher or router part).
    :param name: label in result files.
    """

    name = "forecast_rule"

    def __init__(self, kinds: Optional[Iterable[DecisionKind]] = None, name: str = "forecast_rule") -> None:
        if kinds is not None:
            self.kinds = frozenset(kinds)
        self.name = name
        self.forecast: Optional[ForecastWait] = None

    def __repr__(self) -> str:
        return f"ForecastRuleController(kinds={sorted(k.name for k in self.kinds)})"

    def reset(self, sim: Simulator) -> None:
        self.forecast = ForecastWait(sim)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        if self.forecast is None or self.forecast.sim is not sim:
            self.reset(sim)
        now = sim.elapsed_steps
        out: dict[int, int] = {}
        for d in sorted(decisions, key=lambda d: (d.kind == DecisionKind.DISPATCH, d.handle)):
            path = self.forecast.path(d.handle)
            if d.kind == DecisionKind.DISPATCH:
                go = path is not None and path.times[0] == now + 1
                action = int(DispatchAction.DISPATCH) if go else int(DispatchAction.WAIT)
            elif path is None:
                action = int(RoutingAction.PLANNED)
            elif len(path.states) < 2 or path.times[1] - now > int(sim.steps_per_cell[d.handle]):
                action = int(RoutingAction.STOP)
            else:
                _, alt = sim.next_states(d.handle)
                action = int(RoutingAction.DEVIATE) if path.states[1] == alt else int(RoutingAction.PLANNED)
            out[d.handle] = d.or_hold(action)
            if path is not None and out[d.handle] != HOLD[d.kind]:
                self.forecast.reserve(d.handle, path)
        return out
