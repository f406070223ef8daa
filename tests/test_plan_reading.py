"""The plan-reading agent (sb3_flatland.controllers.plan_reading, the shipped ``maze``), its students' network
(sb3_flatland.nets.student) and their inputs (sb3_flatland.observations.student_inputs).

Hand-made rails (tests/rails.py); times follow Flatland 4.3 at speed 1 (see tests/test_sim.py)."""

from __future__ import annotations

import functools
import os
import sys
import warnings

import numpy as np
import pytest
import torch

from sb3_flatland.controllers.plan_reading import PlanReadingController
from sb3_flatland.controllers.pp_decisions import PPDecisionController
from sb3_flatland.errors import StudentModelError
from sb3_flatland.evaluation import play_out
from sb3_flatland.levels import make_env
from sb3_flatland.models import model_path
from sb3_flatland.nets.student import FittedStudent
from sb3_flatland.observations.student_inputs import (
    INPUT_WIDTHS, INPUTS, LAYERS, DecisionInputs, check_inputs, informative,
)
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, W, Train, build_env  # noqa: E402

SHIELD = SimOptions(shield=True)
#: The passing loop: A east from (1, 1) to (1, 7), B west from (1, 6) to (1, 0), C behind A from step 2.
TRAINS = [Train((1, 1), E, (1, 7)), Train((1, 6), W, (1, 0)), Train((1, 1), E, (1, 7), earliest_departure=2)]
RESCHEDULER = functools.partial(make_controller, "rescheduler")


def student(inputs, weight, bias, layer: str = "routing") -> FittedStudent:
    """A student without hidden layers (logits = weight @ x + bias) on standardised-as-is inputs."""
    n = sum(INPUT_WIDTHS[layer][i] for i in inputs)
    w = torch.as_tensor(np.asarray(weight, dtype=np.float32).reshape(3, n))
    state = {"0.weight": w, "0.bias": torch.as_tensor(np.asarray(bias, dtype=np.float32))}
    return FittedStudent(tuple(inputs), np.zeros(n, np.float32), np.ones(n, np.float32), state, ())


def saved(tmp_path, students: dict) -> dict:
    out = {}
    for layer, s in students.items():
        s.save(tmp_path / f"{layer}.student")
        out[layer] = tmp_path / f"{layer}.student"
    return out


def arrivals(controller) -> list:
    sim = Simulator(build_env(rails.passing_loop(), TRAINS, 40), options=SHIELD)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        controller.reset(sim)
        play_out(controller, sim)
    return [a.arrival_time for a in sim.env.agents]


# ------------------------------------------------------------------------------------------------------ inputs
def test_every_inputs_width_is_what_the_builder_gives_on_a_level():
    sim = Simulator(make_env(0, 0), options=SHIELD)
    planner = make_controller("rescheduler")
    planner.reset(sim)
    inputs = DecisionInputs(sim, planner=planner)
    seen = set()
    while not sim.done and len(seen) < 2:
        pending = sim.pending
        answers = planner.act(sim, pending) if pending else {}
        for layer, kind in LAYERS.items():
            ds = informative([d for d in pending if d.kind == kind])
            if ds:
                for name in INPUTS:
                    assert inputs.build(kind, ds, (name,), answers).shape == (len(ds), INPUT_WIDTHS[layer][name])
                seen.add(layer)
        sim.step(answers)
    assert seen == set(LAYERS)


def test_the_planned_wait_reads_the_plan():
    # At step 0 the rescheduler moves A now (wait 0); C may not leave before step 2.
    sim = Simulator(build_env(rails.passing_loop(), TRAINS, 40), options=SHIELD)
    planner = make_controller("rescheduler")
    planner.reset(sim)
    answers = planner.act(sim, sim.pending)
    a = [d for d in sim.pending if d.handle == 0]
    wait, action = DecisionInputs(sim, planner=planner).oracle(a, answers)
    assert wait.tolist() == [[0.0, 1.0]] and action[0, answers[0]] == 1.0 and action.sum() == 1.0


def test_unknown_inputs_and_oracle_inputs_without_a_planner_are_refused():
    with pytest.raises(StudentModelError, match="'plan'"):
        check_inputs(("paper", "plan"))
    sim = Simulator(build_env(rails.passing_loop(), TRAINS, 40), options=SHIELD)
    with pytest.raises(StudentModelError, match="need the planner's plan"):
        DecisionInputs(sim).build(sim.pending[0].kind, sim.pending[:1], ("oracle_wait",))


# ----------------------------------------------------------------------------------------------- the controller
def test_a_student_that_copies_the_plan_is_the_rescheduler_move_for_move(tmp_path):
    copy = {layer: student(("oracle_action",), 10 * np.eye(3), np.zeros(3), layer) for layer in LAYERS}
    reading = PlanReadingController(saved(tmp_path, copy), planner=RESCHEDULER, name="copy")
    assert arrivals(reading) == arrivals(make_controller("rescheduler")) == [8, 10, 9]


def test_the_students_decide_not_the_planner(tmp_path):
    # A dispatcher student that always says Wait (bias toward action 1) leaves every train off the map.
    models = {"dispatch": student(("oracle_action",), np.zeros((3, 3)), [0.0, 1.0, 0.0], "dispatch"),
              "routing": student(("oracle_action",), 10 * np.eye(3), np.zeros(3))}
    assert arrivals(PlanReadingController(saved(tmp_path, models), planner=RESCHEDULER)) == [None, None, None]


def test_a_student_without_plan_inputs_runs_no_planner(tmp_path):
    models = {layer: student(("forecast_wait",), np.zeros((3, 3)), [1.0, 0.0, 0.0], layer) for layer in LAYERS}
    c = PlanReadingController(saved(tmp_path, models))
    assert not c.needs_planner and arrivals(c) == arrivals(make_controller("greedy"))  # Dispatch / Planned at once


def test_bad_models_give_specific_errors(tmp_path):
    good = saved(tmp_path, {layer: student(("oracle_wait",), np.zeros((3, 2)), np.zeros(3), layer) for layer in LAYERS})
    with pytest.raises(StudentModelError, match="one student model per layer"):
        PlanReadingController({"dispatch": good["dispatch"]}, planner=RESCHEDULER)
    with pytest.raises(StudentModelError, match="read the plan .*give a planner"):
        PlanReadingController(good)
    with pytest.raises(StudentModelError, match="no student model at"):
        PlanReadingController({**good, "routing": tmp_path / "missing.student"}, planner=RESCHEDULER)
    with pytest.raises(StudentModelError, match="is not a saved student model"):
        PlanReadingController({**good, "routing": model_path("maze_paper_routing")}, planner=RESCHEDULER)
    # The shipped students swapped: each is refused as a model of the other layer.
    with pytest.raises(StudentModelError, match="takes 567 inputs, not the 161 .* a model of the dispatch layer"):
        FittedStudent.load(model_path("maze_dispatch"), layer="routing")
    with pytest.raises(StudentModelError, match="takes 161 inputs, not the 567 .* a model of the routing layer"):
        FittedStudent.load(model_path("maze_routing"), layer="dispatch")
    bad = student(("oracle_wait",), np.zeros((3, 2)), np.zeros(3))
    torch.save({"inputs": ["plan"], "mean": bad.mean, "scale": bad.scale, "state": bad.state, "hidden": []},
               tmp_path / "unknown.student")
    with pytest.raises(StudentModelError, match="unknown student input.*'plan'"):
        FittedStudent.load(tmp_path / "unknown.student")



def test_the_shipped_maze_is_the_probes_student_on_every_test_episode():
    """The records of ``maze`` (scripts/evaluate.py, at both speed profiles) and of the probe's paper+oracle_wait
    student, whose models it ships, agree on every metric of all 500 test episodes."""
    from pathlib import Path

    from sb3_flatland.evaluation import read_records
    from sb3_flatland.sim.metrics import EpisodeMetrics

    results = Path(__file__).resolve().parent.parent / "results"

    def by_episode(names, controller: str) -> dict:
        return {(r["level"], r["seed"]): [r[k] for k in EpisodeMetrics.field_names()]
                for name in names for r in read_records(results / name) if r["controller"] == controller}

    shipped = by_episode(["maze_plan_reading.csv", "fractional_maze.csv"], "maze@shield")
    probe = by_episode(["maze_speeds_test.csv"], "probe:paper+oracle_wait@shield")
    assert len(shipped) == 500 and shipped.keys() == probe.keys()
    same = [all(x == y or (x != x and y != y) for x, y in zip(shipped[k], probe[k])) for k in shipped]
    assert all(same), sum(not s for s in same)
