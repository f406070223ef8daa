"""Speed-impact and action-distribution analyses at toy size (level 0, 2 seeds / episodes)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from sb3_flatland.analysis import actions, speed
from sb3_flatland.levels import LEVELS, make_env

ROOT = Path(__file__).resolve().parent.parent
SEEDS = [0, 1]


def _script(name: str):
    return importlib.import_module(f"sb3_flatland.commands.{name}")


@pytest.fixture(scope="module")
def timetable_result():
    return speed.speed_impact(0, SEEDS, mode="timetable")


def test_definitions_match_timetable(timetable_result):
    for profile, r in timetable_result.results.items():
        lvl = LEVELS[0] if profile == "constant" else LEVELS[0].with_speed_profile("fractional")
        for i, seed in enumerate(SEEDS):
            env = make_env(lvl, seed)
            ed = [a.earliest_departure for a in env.agents]
            la = [a.latest_arrival for a in env.agents]
            assert r.windows[i] == max(la) - min(ed)
            brute = [sum(1 for e, a in zip(ed, la) if e <= t <= a) for t in range(r.counts.shape[1])]
            assert r.counts[i].tolist() == brute
            assert r.peaks[i] == max(brute)
        assert r.counts.shape[0] == len(SEEDS)


def test_active_counts_edges():
    assert speed.active_counts([0, 2, 5], [3, 2, 9], 6).tolist() == [1, 1, 2, 1, 0, 1, 1]
    assert speed.operational_window([4, 2, 7], [10, 30, 12]) == 28


def test_fractional_window_longer(timetable_result):
    const, frac = timetable_result.results["constant"], timetable_result.results["fractional"]
    assert all(f > c for f, c in zip(frac.windows, const.windows))
    mean, lo, hi = const.curve()
    assert np.all(lo <= mean + 1e-9) and np.all(mean <= hi + 1e-9)


def test_simulated_mode_counts_on_map():
    res = speed.speed_impact(0, [0], mode="simulated", controller="greedy", profiles=("constant",))
    r = res.results["constant"]
    assert r.counts.min() >= 0 and r.counts.max() <= LEVELS[0].n_trains
    assert r.counts.max() > 0


def test_speed_script_outputs(tmp_path, capsys):
    out = tmp_path / "speed"
    assert _script("speed_analysis").main(["--level", "0", "--seeds", "2", "--out", str(out), "--no-progress"]) == 0
    for ext in (".md", ".png", ".csv"):
        assert out.with_suffix(ext).exists()
    assert out.with_suffix(".png").stat().st_size > 10_000
    md = out.with_suffix(".md").read_text()
    assert "operational window" in md and "fractional" in md and "git revision" in md
    assert "constant" in capsys.readouterr().out


@pytest.mark.parametrize(
    "name,args,needle",
    [
        ("speed_analysis", ["--level", "9"], "unknown level"),
        ("speed_analysis", ["--seeds", "0"], "--seeds"),
        ("action_distribution", ["--model", "no/such/model.zip"], "does not exist"),
        ("action_distribution", ["--controller", "random", "--level", "x"], "unknown level"),
        ("action_distribution", ["--controller", "greedy"], "cannot decide"),
        ("action_distribution", [], "required"),
        ("action_distribution", ["--controller", "random", "--decision-set", "nowhere"], "unknown --decision-set 'nowhere'"),
    ],
)
def test_bad_args_one_line_exit_2(name, args, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        _script(name).main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err


@pytest.fixture(scope="module")
def random_dist():
    return actions.collect_action_distribution(0, 2, model=None, seed=0)


@pytest.fixture(scope="module")
def paper_dist():
    return actions.collect_action_distribution(0, 2, model=None, seed=0, decision_set="decision_points")


def test_action_shares(random_dist):
    d = random_dist
    assert d.seeds == [0, 1]
    assert d.decision_set == "signals"
    assert d.counts.shape == (2, len(actions.CLASSES), 5) == (2, 3, 5)
    assert sum(d.class_shares().values()) == pytest.approx(1.0)
    for cls in actions.CLASSES:
        assert sum(d.action_shares(cls).values()) == pytest.approx(1.0)
    off = d.totals[0]
    allowed = {actions.ACTION_NAMES.index("DO_NOTHING"), actions.ACTION_NAMES.index("MOVE_FORWARD")}
    assert all(off[a] == 0 for a in range(5) if a not in allowed)
    noop = actions.ACTION_NAMES.index("DO_NOTHING")
    assert d.totals[1][noop] == 0 and d.totals[2][noop] == 0  # masked on the map
    assert 0 <= d.departure_fraction() <= 1


def test_holding_class_follows_decision_set(random_dist, paper_dist):
    branch, holding = actions.CLASSES.index("on_map_branch"), actions.CLASSES.index("on_map_holding")
    assert paper_dist.decision_set == "decision_points"
    assert paper_dist.totals[holding].sum() == 0  # the paper's set asks only at decision points
    assert paper_dist.totals[branch].sum() > 0
    assert sum(paper_dist.class_shares().values()) == pytest.approx(1.0)
    assert np.isnan(list(paper_dist.action_shares("on_map_holding").values())).all()
    assert random_dist.totals[holding].sum() > 0  # signals adds holding decisions before junctions
    # a holding state has one exit: Planned (one of LEFT/FORWARD/RIGHT) or STOP_MOVING, never DO_NOTHING
    assert random_dist.totals[holding][actions.ACTION_NAMES.index("DO_NOTHING")] == 0
    for d in (random_dist, paper_dist):
        md = actions.markdown_report(d)
        assert f"decision set `{d.decision_set}`" in md
        assert all(f"| {label} |" in md for label in actions.CLASS_LABELS.values())
    from sb3_flatland.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="unknown decision set"):
        actions.collect_action_distribution(0, 1, decision_set="nowhere")


def test_class_counts_add_up_to_decisions(monkeypatch):
    """Per episode, the three classes together count every decision the simulator was asked."""
    from sb3_flatland.envs.monolithic import MonolithicView

    asked: list[int] = []
    step = MonolithicView.step

    def recording_step(self, action):
        out = step(self, action)
        if out[2]:
            asked.append(out[4]["metrics"]["n_decisions"])
        return out

    monkeypatch.setattr(MonolithicView, "step", recording_step)
    for name in ("signals", "decision_points"):
        asked.clear()
        d = actions.collect_action_distribution(0, 2, model=None, seed=1, decision_set=name)
        assert d.counts.sum(axis=(1, 2)).tolist() == asked
        assert d.n_decisions == sum(asked) == int(d.totals.sum())


def test_action_collection_is_seeded(random_dist):
    again = actions.collect_action_distribution(0, 2, model=None, seed=0)
    assert np.array_equal(again.counts, random_dist.counts)


def test_action_script_outputs(tmp_path):
    out = tmp_path / "ad"
    rc = _script("action_distribution").main(
        ["--controller", "random", "--level", "0", "--episodes", "2", "--out", str(out), "--no-progress"]
    )
    assert rc == 0
    assert out.with_suffix(".png").stat().st_size > 10_000
    md = out.with_suffix(".md").read_text()
    assert "fraction of off-map actions that are departures" in md and "git revision" in md
    assert "decision set `signals`" in md and "ON-MAP HOLDING" in md


def test_action_script_decision_set(tmp_path):
    out = tmp_path / "ad_paper"
    rc = _script("action_distribution").main(
        ["--controller", "random", "--level", "0", "--episodes", "1", "--decision-set", "decision_points",
         "--out", str(out), "--no-progress"]
    )
    assert rc == 0
    md = out.with_suffix(".md").read_text()
    assert "decision set `decision_points`" in md
    assert "- ON-MAP HOLDING decisions: 0.0% (0)" in md


def test_action_script_with_untrained_model(tmp_path):
    from sb3_contrib import MaskablePPO

    from sb3_flatland.envs.monolithic import MonolithicView

    path = tmp_path / "mono.zip"
    MaskablePPO("MlpPolicy", MonolithicView(0, seeds=[0]), n_steps=16, batch_size=16, device="cpu").save(path)
    out = tmp_path / "model_ad"
    rc = _script("action_distribution").main(["--model", str(path), "--level", "0", "--episodes", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    md = out.with_suffix(".md").read_text()
    assert "policy `mono`" in md
