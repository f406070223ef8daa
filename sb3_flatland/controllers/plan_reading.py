"""A learned agent that reads a planner's plan: one MLP per layer (:mod:`sb3_flatland.nets.student`) answers every
decision with a choice from the paper's observation and what the planner, run beside it, has planned for the train.

The planner (the ``rescheduler`` for the shipped ``maze``) follows the states the student makes: it repairs and
replans when the trains leave its plan, and under the shield it tells the shield its intended routes, as it does when
it drives alone. The MLPs decide whether to follow the plan's timing; the planner decides nothing itself. The inputs
each MLP reads are named in its file (:mod:`sb3_flatland.observations.student_inputs`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.pp_decisions import PPDecisionController
from sb3_flatland.errors import StudentModelError
from sb3_flatland.nets.student import FittedStudent, predict
from sb3_flatland.observations.student_inputs import LAYERS, ORACLE_INPUTS, DecisionInputs, informative, padded_mask
from sb3_flatland.sim.decisions import Decision
from sb3_flatland.sim.simulator import Simulator


class PlanReadingController(Controller):
    """Both layers answered by fitted students, a planner beside them where their inputs read its plan.

    :param models: ``{"dispatch": path, "routing": path}`` of :class:`~sb3_flatland.nets.student.FittedStudent`
        files.
    :param planner: builds the planner whose plan the oracle inputs read (a fresh one each episode); needed when a
        model reads the plan.
    :param name: label in result files.
    :raises StudentModelError: for a missing layer, a file that is no student of its layer, or a model that reads
        the plan without a planner.
    """

    def __init__(self, models: dict[str, Path | str], planner: Optional[Callable[[], PPDecisionController]] = None,
                 name: str = "plan_reading") -> None:
        missing = [layer for layer in LAYERS if layer not in models]
        if missing or set(models) - set(LAYERS):
            raise StudentModelError(f"give one student model per layer ({', '.join(LAYERS)}), not {sorted(models)}")
        self.students = {layer: FittedStudent.load(models[layer], layer=layer) for layer in LAYERS}
        self._nets = {layer: s.net() for layer, s in self.students.items()}
        self.name = name
        self.needs_planner = any(ORACLE_INPUTS & set(s.inputs) for s in self.students.values())
        if self.needs_planner and planner is None:
            raise StudentModelError(f"{name}: its models read the plan ({', '.join(sorted(ORACLE_INPUTS))}): give a "
                                    f"planner")
        self.make_planner = planner
        self.planner: Optional[PPDecisionController] = None
        self.inputs: Optional[DecisionInputs] = None

    def reset(self, sim: Simulator) -> None:
        self.planner = None
        if self.needs_planner:
            self.planner = self.make_planner()
            self.planner.reset(sim)
        self.inputs = DecisionInputs(sim, planner=self.planner)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        if self.inputs is None or self.inputs.sim is not sim:
            self.reset(sim)
        answers = {d.handle: d.allowed()[0] for d in decisions}
        # The planner is asked every timestep, so its plan follows the states the students make.
        planned = self.planner.act(sim, decisions) if self.planner is not None else None
        for layer, kind in LAYERS.items():
            ds = informative([d for d in decisions if d.kind == kind])
            if not ds:
                continue
            s = self.students[layer]
            x = self.inputs.build(kind, ds, s.inputs, planned)
            chosen = predict(s, x, np.stack([padded_mask(d) for d in ds]), self._nets[layer])
            answers.update({d.handle: int(a) for d, a in zip(ds, chosen.tolist())})
        return answers

    def __repr__(self) -> str:
        inputs = {layer: "+".join(s.inputs) for layer, s in self.students.items()}
        return f"PlanReadingController(name={self.name!r}, inputs={inputs})"
