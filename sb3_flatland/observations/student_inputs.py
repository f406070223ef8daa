"""What a student of the planner sees at a decision: the paper's observation, the forecast, and the plan itself.

The inputs (:data:`INPUTS`), per decision with a choice:

- ``paper``: the paper's observation, flattened: MADS (float32 ``[565]`` at 80 slots: global 5, conflicts
  80 x 2 x 3, active mask 80) or MAPF (``paper`` layout, float32 ``[159]`` = 3 x 53);
- ``forecast``: :class:`~sb3_flatland.sim.forecast.Forecast` along the decision's move options, float32 ``[66]``;
- ``forecast_wait``: :class:`~sb3_flatland.planning.forecast_wait.ForecastWait`, the train's earliest conflict-free
  path around the forecast of the others (its wait before its next move, found, arrival slack), float32 ``[3]``;
- ``oracle_wait``: the planner's plan: timesteps until it moves this train next (/ :data:`WAIT_NORM`, clipped to 1)
  and whether it has a plan for it, float32 ``[2]``;
- ``oracle_action``: the planner's answer itself, one-hot float32 ``[3]`` (a student that copies it is the planner).

The information probe (:mod:`sb3_flatland.analysis.information_probe`) records them; the plan-reading agent
(:mod:`sb3_flatland.controllers.plan_reading`) builds them live.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from sb3_flatland.errors import StudentModelError
from sb3_flatland.observations.builders import DispatchObservation, RoutingObservation
from sb3_flatland.planning.forecast_wait import ForecastWait
from sb3_flatland.sim.decisions import Decision, DecisionKind
from sb3_flatland.sim.forecast import Forecast
from sb3_flatland.sim.simulator import Simulator

#: The inputs a student may draw on, in the order the probe stores them.
INPUTS = ("paper", "forecast", "forecast_wait", "oracle_wait", "oracle_action")
#: The inputs that read the planner's plan: a student drawing on one runs the planner beside it.
ORACLE_INPUTS = frozenset({"oracle_wait", "oracle_action"})
#: The two layers by name.
LAYERS = {"dispatch": DecisionKind.DISPATCH, "routing": DecisionKind.ROUTING}
#: Timesteps of planned wait that read as 1 (longer waits are clipped).
WAIT_NORM = 32.0
#: Width of each input per layer (the dispatch observation at its default 80 slots).
INPUT_WIDTHS = {
    "dispatch": {"paper": 565, "forecast": 66, "forecast_wait": 3, "oracle_wait": 2, "oracle_action": 3},
    "routing": {"paper": 159, "forecast": 66, "forecast_wait": 3, "oracle_wait": 2, "oracle_action": 3},
}


def check_inputs(inputs: Sequence[str]) -> tuple[str, ...]:
    """``inputs`` as a tuple, checked.

    :raises StudentModelError: for an unknown input name.
    """
    bad = [n for n in inputs if n not in INPUTS]
    if bad:
        raise StudentModelError(f"unknown student input(s) {', '.join(map(repr, bad))}; known: {', '.join(INPUTS)}")
    return tuple(inputs)


def input_width(layer: str, inputs: Sequence[str]) -> int:
    """The number of features of ``inputs`` side by side at ``layer`` (``dispatch`` or ``routing``)."""
    return sum(INPUT_WIDTHS[layer][n] for n in check_inputs(inputs))


def informative(decisions: Sequence[Decision]) -> list[Decision]:
    """The decisions with more than one allowed action (the others teach and test nothing)."""
    return [d for d in decisions if int(d.mask.sum()) > 1]


def padded_mask(d: Decision) -> np.ndarray:
    """bool ``[3]``: the decision's mask, padded with False (dispatch decisions have two actions)."""
    out = np.zeros(3, dtype=bool)
    out[: len(d.mask)] = d.mask
    return out


def planned_waits(schedule: Any, now: int, handles: Sequence[int]) -> np.ndarray:
    """float32 ``[m, 2]``: per train, the timesteps until the plan moves it next (/ :data:`WAIT_NORM`, clipped to 1)
    and whether the plan has a next move for it; ``(1, 0)`` without one.

    :param schedule: the planner's schedule (``paths``, ``progress``; None: no plan), synchronised to timestep ``now``.
    """
    wait = np.zeros((len(handles), 2), dtype=np.float32)
    for i, h in enumerate(handles):
        p = schedule.paths[h] if schedule is not None else None
        k = schedule.progress[h] + 1 if p is not None else 0  # the next planned state (0: entering the map)
        if p is None or k >= len(p.times):
            wait[i] = (1.0, 0.0)
            continue
        # The plan enters the next state at times[k]; moving now would enter it at now + 1.
        wait[i] = (min(max(p.times[k] - now - 1, 0) / WAIT_NORM, 1.0), 1.0)
    return wait


class DecisionInputs:
    """Builds every input for the decisions of one simulator.

    :param sim: the simulator.
    :param planner: the planner whose plan the oracle inputs read, a
        :class:`~sb3_flatland.controllers.pp_decisions.PPDecisionController` (None: no oracle inputs can be built).
        It must already have answered (or been asked about) the decisions of the current timestep, so its plan
        follows ``sim``.
    """

    def __init__(self, sim: Simulator, planner: Optional[Any] = None) -> None:
        self.sim = sim
        self.planner = planner
        self.dispatch_obs = DispatchObservation(sim)
        self.routing_obs = RoutingObservation(sim, layout="paper")
        self.forecast = Forecast(sim)
        self._forecast_wait: Optional[ForecastWait] = None  # built on first use: it plans, the others only read

    @property
    def forecast_wait(self) -> ForecastWait:
        if self._forecast_wait is None:
            self._forecast_wait = ForecastWait(self.sim)
        return self._forecast_wait

    def paper(self, kind: DecisionKind, decisions: Sequence[Decision]) -> np.ndarray:
        """float32 ``[m, 565]`` (dispatch) or ``[m, 159]`` (routing): the paper's observations, flattened."""
        m = len(decisions)
        if kind == DecisionKind.DISPATCH:
            b = self.dispatch_obs.batch(decisions)
            return np.concatenate([b["global"].reshape(m, -1), b["conflicts"].reshape(m, -1),
                                   b["active_mask"].reshape(m, -1)], axis=1).astype(np.float32)
        return self.routing_obs.batch(decisions).reshape(m, -1).astype(np.float32)

    def oracle(self, decisions: Sequence[Decision], answers: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(float32 ``[m, 2]`` planned wait and has-plan, float32 ``[m, 3]`` the planner's answer one-hot).

        :param answers: the planner's answers to ``decisions`` at this timestep.
        :raises StudentModelError: without a planner.
        """
        if self.planner is None:
            raise StudentModelError("the oracle inputs need the planner's plan: give DecisionInputs a planner")
        action = np.zeros((len(decisions), 3), dtype=np.float32)
        for i, d in enumerate(decisions):
            action[i, answers[d.handle]] = 1.0
        return planned_waits(self.planner.planner.schedule, self.sim.elapsed_steps, [d.handle for d in decisions]), action

    def build(self, kind: DecisionKind, decisions: Sequence[Decision], inputs: Sequence[str],
              answers: Optional[dict[int, int]] = None) -> np.ndarray:
        """float32 ``[m, F]``: the named inputs of ``decisions`` side by side, in the order given.

        :raises StudentModelError: for an unknown input name, or an oracle input without a planner.
        """
        parts = []
        oracle = None
        for name in check_inputs(inputs):
            if name == "paper":
                parts.append(self.paper(kind, decisions))
            elif name == "forecast":
                parts.append(self.forecast.batch(decisions))
            elif name == "forecast_wait":
                parts.append(np.stack([self.forecast_wait.features(d.handle) for d in decisions]))
            else:
                if oracle is None:
                    oracle = self.oracle(decisions, answers if answers is not None else {})
                parts.append(oracle[0] if name == "oracle_wait" else oracle[1])
        return np.concatenate(parts, axis=1)
