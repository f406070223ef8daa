"""The views table: the one place that tells views apart by name."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import pytest

from sb3_flatland.errors import UnknownNameError
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.views import LAYER_VIEWS, VIEWS, get_view, layer_view, view_of_space

ROOT = Path(__file__).resolve().parents[1]
NAMES = "|".join(VIEWS)
#: A view name compared with ``==`` / ``!=`` or tested for membership of a literal tuple, list or set.
COMPARISON = re.compile(
    rf"""(==|!=)\s*["']({NAMES})["']|["']({NAMES})["']\s*(==|!=)|\bin\s*[(\[{{]\s*["']({NAMES})["']|["']({NAMES})["']\s+(not\s+)?in\b"""
)


def _offenders(paths, root: Path = ROOT) -> list[str]:
    out = []
    for path in paths:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if COMPARISON.search(line.split("#", 1)[0]):
                out.append(f"{path.relative_to(root)}:{n}: {line.strip()}")
    return out


def test_no_view_name_is_compared_outside_the_table():
    paths = [p for p in sorted((ROOT / "sb3_flatland").rglob("*.py")) + sorted((ROOT / "scripts").glob("*.py"))
             if p != ROOT / "sb3_flatland" / "views.py"]
    assert _offenders(paths) == []


def test_the_grep_finds_each_kind_of_comparison(tmp_path):
    f = tmp_path / "m.py"
    f.write_text('a = view == "routing"\nb = "timestep" != v\nc = v in ("dispatch", "x")\nd = "monolithic" in views\n'
                 'e = views["routing"]  # a lookup\n')
    assert [o.split(":")[1] for o in _offenders([f], tmp_path)] == ["1", "2", "3", "4"]


@pytest.mark.parametrize("name", list(VIEWS))
def test_each_view_recognises_its_own_env_space_and_no_other(name):
    spec = get_view(name)
    env = spec.env_class()(level=0)
    assert type(env).view_spec is spec
    assert view_of_space(env.observation_space) is spec
    assert [other for other in VIEWS.values() if other.recognises(env.observation_space)] == [spec]


def test_layers_and_partners():
    assert {k: v.name for k, v in LAYER_VIEWS.items()} == {DecisionKind.DISPATCH: "dispatch", DecisionKind.ROUTING: "routing"}
    assert layer_view(DecisionKind.ROUTING).partner_kind == DecisionKind.DISPATCH
    assert [v.name for v in VIEWS.values() if v.partner_kind is None] == ["monolithic", "timestep"]
    assert [v.name for v in VIEWS.values() if not v.per_decision] == ["timestep"]
    assert [v.name for v in VIEWS.values() if v.flatland_actions] == ["monolithic"]


def test_unknown_view_and_unknown_space():
    with pytest.raises(UnknownNameError, match="unknown view 'joint'; known: dispatch, routing, monolithic, timestep"):
        get_view("joint")
    assert view_of_space(gym.spaces.Box(0, 1, (7,))) is None


def test_the_gymnasium_ids_point_at_the_tables_env_classes():
    """``sb3_flatland/__init__.py`` registers the ids without importing the table (``import sb3_flatland`` stays
    light); the entry points it names are the table's."""
    import sb3_flatland

    assert sorted(sb3_flatland.ENV_IDS.values()) == sorted(spec.env for spec in VIEWS.values())
    for gym_id, entry in sb3_flatland.ENV_IDS.items():
        assert gym.spec(gym_id).entry_point == entry
