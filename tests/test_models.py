"""The registry of shipped checkpoints (sb3_flatland.models): names, files, views, provenance; maze loads from it."""

from __future__ import annotations

from pathlib import Path

import pytest

import sb3_flatland
from sb3_flatland.errors import UnknownNameError
from sb3_flatland.models import MODELS_DIR, SHIPPED_MODELS, ShippedModel, model_path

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
    from sb3_flatland.training.sb3 import checkpoint_decision_set

    entry = SHIPPED_MODELS[name]
    assert isinstance(entry, ShippedModel) and entry.name == name
    path = model_path(name)
    assert path == MODELS_DIR / entry.file and path.is_file()
    assert path.parent == PACKAGE / "models"  # package data, never results/
    PolicyController.load(path, view=entry.view)  # a model of the view the entry says
    assert checkpoint_decision_set(path) == "signals"
    with pytest.raises(AttributeError):
        entry.name = "other"  # frozen


@pytest.mark.parametrize("name", sorted(SHIPPED_MODELS))
def test_provenance_is_the_training_reports(name):
    entry = SHIPPED_MODELS[name]
    assert entry.revision and entry.recipe.startswith("make ")
    reports = sorted(ROOT.glob(entry.reports))
    assert reports, entry.reports
    # The stage's command as its run recorded it (export copies it next to the curve).
    (command,) = [p for p in reports if p.name.endswith("_command.txt")]
    assert command.read_text().strip() == entry.command


def test_the_maze_controller_loads_the_shipped_models(monkeypatch):
    from sb3_flatland.registry import make_controller
    from sb3_flatland.controllers.policy import PolicyController

    loaded = []
    original = PolicyController.load.__func__

    def load(cls, path, *args, **kwargs):
        loaded.append(Path(path))
        return original(cls, path, *args, **kwargs)

    monkeypatch.setattr(PolicyController, "load", classmethod(load))
    make_controller("maze")
    assert loaded == [model_path("maze_dispatch"), model_path("maze_routing")]
