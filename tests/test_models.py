"""The registry of shipped checkpoints (sb3_flatland.models): names, files, views, provenance; maze and judge load
from it."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

import sb3_flatland
from sb3_flatland.errors import UnknownNameError
from sb3_flatland.evaluation import read_records
from sb3_flatland.models import MODELS_DIR, SHIPPED_MODELS, ShippedModel, model_path
from sb3_flatland.sim.metrics import EpisodeMetrics
from test_results import _same

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = Path(sb3_flatland.__file__).resolve().parent


def test_an_unknown_name_raises_and_names_the_known_ones():
    with pytest.raises(UnknownNameError) as exc:
        model_path("maze_dispach")
    for name in SHIPPED_MODELS:
        assert name in str(exc.value)


@pytest.mark.parametrize("name", sorted(SHIPPED_MODELS))
def test_every_shipped_model_is_a_package_file_of_its_view(name):
    from sb3_flatland.controllers.policy import PolicyController
    from sb3_flatland.nets.judge import JudgeNet, load_judge
    from sb3_flatland.nets.student import FittedStudent
    from sb3_flatland.training.sb3 import checkpoint_decision_set

    entry = SHIPPED_MODELS[name]
    assert isinstance(entry, ShippedModel) and entry.name == name
    path = model_path(name)
    assert path == MODELS_DIR / entry.file and path.is_file()
    assert path.parent == PACKAGE / "models"  # package data, never results/
    assert entry.format in ("sb3", "judge", "student")
    if entry.format == "sb3":
        PolicyController.load(path, view=entry.view)  # a model of the view the entry says
        assert checkpoint_decision_set(path) == "signals"
    elif entry.format == "student":  # a student of the layer the entry says
        FittedStudent.load(path, layer=entry.view)
    else:  # a judge answers dispatch decisions only
        assert entry.view == "dispatch" and isinstance(load_judge(path)[0], JudgeNet)
    with pytest.raises(AttributeError):
        entry.name = "other"  # frozen


@pytest.mark.parametrize("name", sorted(SHIPPED_MODELS))
def test_provenance_is_the_training_reports(name):
    entry = SHIPPED_MODELS[name]
    assert entry.revision and entry.recipe.startswith("make ")
    reports = sorted(ROOT.glob(entry.reports))
    assert reports, entry.reports
    if entry.format == "student":
        # The probe's reports record the command that fitted the students (the held-out table and the roll-outs).
        commands = {line for p in reports for line in p.read_text().splitlines() if line.startswith("- command:")}
        assert commands == {f"- command: `{entry.command}`"}
    elif entry.format == "sb3":
        # The stage's command as its run recorded it (export copies it next to the curve).
        (command,) = [p for p in reports if p.name.endswith("_command.txt")]
        assert command.read_text().strip() == entry.command
    else:  # the tuning's run folder: its config.yml records the command, and the shipped file is its tuned.judge
        (config,) = [p for p in reports if p.name == "config.yml"]
        assert " ".join(yaml.safe_load(config.read_text())["command"].split()) == entry.command
        (tuned,) = [p for p in reports if p.name == "tuned.judge"]
        assert tuned.read_bytes() == entry.path.read_bytes()


def test_the_maze_paper_controller_loads_the_shipped_models(monkeypatch):
    from sb3_flatland.registry import make_controller
    from sb3_flatland.controllers.policy import PolicyController

    loaded = []
    original = PolicyController.load.__func__

    def load(cls, path, *args, **kwargs):
        loaded.append(Path(path))
        return original(cls, path, *args, **kwargs)

    monkeypatch.setattr(PolicyController, "load", classmethod(load))
    make_controller("maze_paper")
    assert loaded == [model_path("maze_paper_dispatch"), model_path("maze_paper_routing")]


def test_the_maze_controller_reads_the_shipped_students_and_the_reschedulers_plan():
    from sb3_flatland.controllers.plan_reading import PlanReadingController
    from sb3_flatland.nets.student import FittedStudent
    from sb3_flatland.registry import make_controller

    c = make_controller("maze")
    assert isinstance(c, PlanReadingController) and c.name == "maze" and c.needs_planner
    for layer in ("dispatch", "routing"):
        shipped = FittedStudent.load(model_path(f"maze_{layer}"))
        assert c.students[layer].inputs == shipped.inputs == ("paper", "oracle_wait")
        assert all((c.students[layer].state[k] == v).all() for k, v in shipped.state.items())
    # The planner beside it is the rescheduler, option for option.
    assert repr(c.make_planner().planner) == repr(make_controller("rescheduler").planner)
    assert c.make_planner().tell_shield


def test_the_judge_controller_is_the_shipped_judge_behind_greedy_routing():
    from sb3_flatland.controllers.greedy import GreedyRouter
    from sb3_flatland.controllers.judge import JudgeDispatcher
    from sb3_flatland.evaluation import evaluate_episode
    from sb3_flatland.nets.judge import load_judge
    from sb3_flatland.registry import make_controller, resolve_partner
    from sb3_flatland.sim.decisions import DecisionKind
    from sb3_flatland.sim.options import SimOptions

    c = make_controller("judge")
    assert isinstance(c.dispatcher, JudgeDispatcher) and isinstance(c.router, GreedyRouter)
    assert c.dispatcher.net.by_trains == load_judge(model_path("judge_dispatch"))[0].by_trains
    assert isinstance(resolve_partner("judge", DecisionKind.DISPATCH), JudgeDispatcher)  # a dispatcher part too
    # The name plays the episode the tuned file's record holds (level 0 under the shield, test seed 3).
    record = [r for r in read_records(ROOT / "results" / "judge_tuned.csv")
              if r["controller"] == "results/judge_tuning/greedy/tuned.judge+greedy@shield" and r["level"] == "0"
              and r["seed"] == 3]
    assert len(record) == 1
    metrics = evaluate_episode("judge", 0, 3, options=SimOptions(shield=True)).metrics.as_dict()
    for k in set(EpisodeMetrics.field_names()) - {"wall_time_s"}:
        assert _same(float(record[0][k]), float(metrics[k])), (k, record[0][k], metrics[k])
