"""The judge dispatcher (controllers/judge.py), its features (observations/judge.py), its network (nets/judge.py) and
its training loop (training/judge.py), on hand-made rails where the outcomes follow from the rail.

Movement facts used below (shared/DESIGN.md): a train dispatched at step t stands on its start cell at t + 1 and
moves one cell per step; a train removed at its target frees the track.
"""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np
import pytest

from sb3_flatland.controllers.base import HierarchicalController
from sb3_flatland.controllers.greedy import GreedyRouter
from sb3_flatland.controllers.judge import JudgeDispatcher
from sb3_flatland.errors import PartnerModelError, ResultsFileError, UnknownNameError
from sb3_flatland.evaluation import evaluate_episode, run_episode
from sb3_flatland.nets.judge import JudgeNet, load_judge, save_judge
from sb3_flatland.observations.judge import JUDGE_FEATURES, N_JUDGE_FEATURES, ReleaseFeatures
from sb3_flatland.registry import make_controller, resolve_partner
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.training.judge import JudgeConfig, JudgeRun, auc, fit_judge, release_labels

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, W, Train, build_env  # noqa: E402


def play(judge: JudgeDispatcher, sim: Simulator) -> list[tuple[int, int]]:
    """Run the judge behind the greedy router; return its releases as (handle, step)."""
    run_episode(HierarchicalController(judge, GreedyRouter()), sim)
    return [(h, t) for h, t, *_ in judge.releases]


# ------------------------------------------------------------------------------------------------- labels
def test_labels_are_what_happened_to_each_released_train():
    # Threshold 0: every train is released at step 1. On row 0 the trains 0 (east) and 1 (west) run into each other
    # head-on and deadlock; train 2 has row 1 to itself and arrives on (1, 8) at 1 + 1 + 7 = 9.
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1)), Train((1, 1), E, (1, 8))]
    sim = Simulator(build_env(rails.two_tracks(), trains, 60))
    judge = JudgeDispatcher(threshold=0.0, record=True)
    assert play(judge, sim) == [(0, 1), (1, 1), (2, 1)]
    assert [a.arrival_time for a in sim.env.agents] == [None, None, 9]
    assert release_labels(sim, judge.releases).tolist() == [0, 0, 1]


def test_the_rule_holds_a_train_that_would_meet_a_released_one_head_on():
    # The conflict-aware rule (no network, threshold 0.5): train 0 is released at step 1; train 1's only path meets
    # it head-on, so train 1 waits until train 0 has arrived on (0, 8) at step 9 and is released then. Both arrive.
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]
    sim = Simulator(build_env(rails.single_track(), trains, 60))
    judge = JudgeDispatcher(record=True)
    assert play(judge, sim) == [(0, 1), (1, 9)]
    assert [a.arrival_time for a in sim.env.agents] == [9, 17]
    assert release_labels(sim, judge.releases).tolist() == [1, 1]
    probabilities = [p for *_, p, _ in judge.releases]
    assert probabilities == [1.0, 1.0]


def test_without_a_network_the_judge_is_the_conflict_aware_dispatcher():
    options = SimOptions(shield=True)
    judge = HierarchicalController(JudgeDispatcher(), GreedyRouter(), name="rule")
    for level, seed in [(2, 0), (4, 1)]:
        a = evaluate_episode("conflict_aware", level, seed, options=options).metrics.as_dict()
        b = evaluate_episode(judge, level, seed, options=options).metrics.as_dict()
        assert a == b


# ----------------------------------------------------------------------------------------------- features
def test_features_of_two_trains_at_both_ends_of_a_single_track():
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]
    sim = Simulator(build_env(rails.single_track(), trains, 60))
    assert sim.elapsed_steps == 1 and [d.handle for d in sim.pending] == [0, 1]
    features = ReleaseFeatures()
    rows = features.build(sim, [0, 1])
    assert rows.shape == (2, N_JUDGE_FEATURES) and rows.dtype == np.float32
    f = dict(zip(JUDGE_FEATURES, rows[1].tolist()))
    # Nobody on the map: no conflicts; both trains wait; 7 cells of travel take 1 + 7 steps.
    assert f["map_occupancy"] == 0 and f["head_on"] == 0 and f["n_sharing"] == 0
    assert f["first_conflict"] == 1 and f["first_head_on"] == 1 and f["conflict_cells"] == 0
    assert f["waiting"] == 1 and f["speed"] == 1
    assert f["remaining_time"] == pytest.approx(59 / 60) and f["travel_time"] == pytest.approx(8 / 60)
    assert f["released_head_on"] == 0 and f["released_now"] == 0
    # Once train 0 is released, train 1's one path meets it head-on.
    from sb3_flatland.sim.conflicts import Reservations

    released = Reservations(sim, handles=[])
    released.add(0, sim.planned_path(0), offset=1)
    after = dict(zip(JUDGE_FEATURES, features.with_released(sim, rows[1], 1, released, 1).tolist()))
    assert after["released_head_on"] == 1.0 and after["released_now"] == 0.5
    # Step on: train 0 on the map, train 1 still waiting, its path now meets train 0 head-on on the map.
    sim.step({0: 0, 1: 1})
    f = dict(zip(JUDGE_FEATURES, features.build(sim, [1])[0].tolist()))
    assert f["map_occupancy"] == 0.5 and f["head_on"] == 1 and f["head_on_paths"] == 1
    assert f["n_head_on"] == pytest.approx(0.1) and f["n_sharing"] == pytest.approx(0.1)
    assert f["waiting"] == 0.5


class _Constant(JudgeNet):
    """A network that gives every train the same probability."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def predict(self, x):
        return np.full(len(x), self.p)


def test_the_margin_is_how_sure_the_judge_must_be_to_overrule_the_rule():
    # The standoff of the test above: the rule releases train 0 and holds train 1 at step 1. A judge giving every
    # train 0.6 with threshold 0.5 releases both alone (margin 0); with margin 0.2 it needs 0.7 to release train 1
    # against the rule (it holds it) and 0.3 to keep train 0 released with it (it releases it).
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]

    def first_releases(margin, p=0.6):
        sim = Simulator(build_env(rails.single_track(), trains, 60))
        judge = JudgeDispatcher(_Constant(p), threshold=0.5, margin=margin)
        return judge.act(sim, sim.pending)

    assert first_releases(0.0) == {0: 0, 1: 0}
    assert first_releases(0.2) == {0: 0, 1: 1}
    assert first_releases(0.2, p=0.25) == {0: 1, 1: 1}  # below 0.5 - 0.2: it overrules the rule's release
    assert first_releases(1.0, p=0.0) == {0: 0, 1: 1}  # margin 1: the rule whatever the network says
    with pytest.raises(ValueError, match="margin"):
        JudgeDispatcher(margin=2.0)


def test_exploration_releases_held_trains_and_replays_with_its_seed():
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]

    def releases(seed):
        sim = Simulator(build_env(rails.single_track(), trains, 60))
        return play(JudgeDispatcher(explore=1.0, seed=seed, record=True), sim)

    # explore=1 releases train 1 at step 1 although the rule would hold it.
    assert releases(0) == [(0, 1), (1, 1)] == releases(0)


# ---------------------------------------------------------------------------------------------- the network
def test_fit_separates_a_separable_outcome_and_saves_and_loads(tmp_path):
    gen = np.random.default_rng(0)
    x = gen.normal(size=(400, N_JUDGE_FEATURES)).astype(np.float32)
    y = (x[:, 5] > 0).astype(np.int8)
    net, stats = fit_judge(x, y, hidden=(16,), epochs=300, seed=0)
    assert stats["auc"] > 0.95 and stats["samples"] == 400
    assert stats["positive_rate"] == pytest.approx(y.mean())
    net.threshold = 0.7
    path = save_judge(net, tmp_path / "a.judge", {"round": 3})
    loaded, meta = load_judge(path)
    assert meta == {"round": 3} and loaded.threshold == 0.7
    np.testing.assert_allclose(loaded.predict(x[:10]), net.predict(x[:10]))
    judge = resolve_partner(str(path), DecisionKind.DISPATCH)
    assert isinstance(judge, JudgeDispatcher) and judge.threshold == 0.7
    assert make_controller(f"{path}+greedy").dispatcher.net is not None
    from sb3_flatland.reporting import method_family

    assert method_family(f"{path}+greedy") == "RL" and method_family("guarded:greedy+greedy") == "heuristic"


def test_fit_and_load_refuse_what_they_cannot_use(tmp_path):
    with pytest.raises(ValueError, match="too few"):
        fit_judge(np.zeros((10, N_JUDGE_FEATURES)), np.zeros(10))
    with pytest.raises(ValueError, match="too few"):
        fit_judge(np.zeros((50, N_JUDGE_FEATURES)), np.ones(50))
    with pytest.raises(ValueError, match="ends with .judge"):
        save_judge(JudgeNet(), tmp_path / "a.pt")
    (tmp_path / "bad.judge").write_text("not a judge")
    with pytest.raises(PartnerModelError, match="not a saved judge"):
        load_judge(tmp_path / "bad.judge")
    with pytest.raises(PartnerModelError):
        load_judge(tmp_path / "missing.judge")
    path = save_judge(JudgeNet(), tmp_path / "ok.judge")
    with pytest.raises(UnknownNameError, match="dispatch decisions only"):
        make_controller(f"greedy+{path}")
    with pytest.raises(UnknownNameError, match="name its router too"):
        make_controller(str(path))
    with pytest.raises(ValueError, match="threshold"):
        JudgeDispatcher(threshold=1.5)
    with pytest.raises(ValueError, match="explore"):
        JudgeDispatcher(explore=-0.1)


def test_auc_exact_values():
    assert auc(np.array([0, 0, 1, 1]), np.array([0.1, 0.2, 0.3, 0.4])) == 1.0
    assert auc(np.array([1, 1, 0, 0]), np.array([0.1, 0.2, 0.3, 0.4])) == 0.0
    assert auc(np.array([0, 1]), np.array([0.5, 0.5])) == 0.5
    assert auc(np.array([0, 1, 0, 1]), np.array([0.1, 0.2, 0.3, 0.4])) == 0.75
    assert np.isnan(auc(np.array([1, 1]), np.array([0.1, 0.2])))


# ------------------------------------------------------------------------------------------------ the loop
def test_a_short_run_writes_its_rounds_and_resumes(tmp_path):
    warnings.simplefilter("ignore")
    config = JudgeConfig(levels=("1",), rounds=1, episodes=3, validation_seeds=1, thresholds=(0.3, 0.6), epochs=2)
    out = tmp_path / "run"
    best = JudgeRun(config, out, progress=False, command="test").run()
    assert best == out / "best.judge" and (out / "round_0.judge").is_file() and (out / "data" / "round_0.npz").is_file()
    assert (out / "curve.png").stat().st_size > 0
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0].split(",")[:5] == ["round", "threshold", "margin", "samples", "sim_steps"] and [r.split(",")[0] for r in rows[1:]] == ["-1", "0"]
    net, meta = load_judge(best)
    assert net.threshold in (0.3, 0.6) and set(meta["threshold_scores"]) == {"0.3/0", "0.6/0"}
    with np.load(out / "data" / "round_0.npz") as data:
        assert data["features"].shape == (len(data["labels"]), N_JUDGE_FEATURES) and len(data["labels"]) >= 20
        assert int(data["sim_steps"]) >= 3 * 10 and data["advantage"].size == 0  # arrival labels: no played-on branches
    stamp = (out / "round_0.judge").stat().st_mtime_ns
    JudgeRun(config, out, progress=False).run()  # resumed: nothing is redone
    assert (out / "round_0.judge").stat().st_mtime_ns == stamp
    with pytest.raises(ResultsFileError, match="another run"):
        JudgeRun(JudgeConfig(levels=("1",), rounds=2), out, progress=False).run()


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="rounds"):
        JudgeConfig(rounds=0)
    with pytest.raises(ValueError, match="explore"):
        JudgeConfig(explore=2.0)
    with pytest.raises(ValueError, match="thresholds"):
        JudgeConfig(thresholds=())
    with pytest.raises(Exception, match="level"):
        JudgeConfig(levels=("9",))
    with pytest.raises(UnknownNameError, match="routing partner"):
        JudgeConfig(router="nope")


def test_advantage_labels_play_the_episode_on_both_ways():
    # Single track, both ends, no shield, the rule dispatching: at step 1 it releases train 0 and holds train 1.
    # Releasing train 1 as well sends both into the track head-on: 0 trains delivered (the episode runs to T_max = 60:
    # 59 steps) against 2 when it is held (train 0 arrives at 9, train 1 leaves then and arrives at 17: 16 steps).
    # Holding train 0 instead costs nothing: the rule releases it a step later and both still arrive.
    from sb3_flatland.controllers.conflict_aware import ConflictAwareDispatcher
    from sb3_flatland.training.judge import release_advantage

    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]
    sim = Simulator(build_env(rails.single_track(), trains, 60))
    controller = HierarchicalController(ConflictAwareDispatcher(), GreedyRouter())
    answers = controller.act(sim, sim.pending)
    assert answers == {0: 0, 1: 1}
    assert release_advantage(sim, controller, answers, 1) == (-2, 59 + 16)
    assert release_advantage(sim, controller, answers, 0)[0] == 0
    assert sim.elapsed_steps == 1 and [d.handle for d in sim.pending] == [0, 1]  # left as it was
    sim.step(answers)
    assert sim.positions[0] >= 0 and sim.positions[1] < 0


# ----------------------------------------------------------------------------------- a setting per train count
def test_a_setting_per_train_count_is_taken_up_at_each_episode(tmp_path):
    # The standoff of the margin test: at p = 0.6 margin 0 releases both trains, margin 0.2 holds train 1.
    net = _Constant(0.6)
    net.by_trains = {1: (0.5, 0.0), 2: (0.5, 0.2)}
    assert net.setting(1) == (0.5, 0.0) and net.setting(2) == net.setting(80) == (0.5, 0.2)
    trains = [Train((0, 1), E, (0, 8)), Train((0, 8), W, (0, 1))]

    def first_releases(judge):
        sim = Simulator(build_env(rails.single_track(), trains, 60))
        judge.reset(sim)
        return (judge.threshold, judge.margin), judge.act(sim, sim.pending)

    assert first_releases(JudgeDispatcher(net)) == ((0.5, 0.2), {0: 0, 1: 1})
    net.by_trains = {1: (0.5, 0.2), 5: (0.5, 0.0)}  # two trains: the entry of 1 train, the largest count <= 2
    assert first_releases(JudgeDispatcher(net)) == ((0.5, 0.2), {0: 0, 1: 1})
    net.by_trains = {5: (0.5, 0.0), 9: (0.5, 0.2)}  # below every count: the smallest's
    assert first_releases(JudgeDispatcher(net)) == ((0.5, 0.0), {0: 0, 1: 0})
    assert first_releases(JudgeDispatcher(net, margin=0.2)) == ((0.5, 0.2), {0: 0, 1: 1})  # a given value stays
    assert JudgeNet().setting(80) == (0.5, 0.0)  # no table: the judge's own
    path = save_judge(JudgeNet(threshold=0.4, by_trains={10: (0.3, 0.1), 7: (0.6, 1.0)}), tmp_path / "a.judge")
    loaded = load_judge(path)[0]
    assert loaded.by_trains == {7: (0.6, 1.0), 10: (0.3, 0.1)} and loaded.threshold == 0.4
    with pytest.raises(ValueError, match="by_trains"):
        JudgeNet(by_trains={0: (0.5, 0.1)})
    with pytest.raises(ValueError, match="by_trains"):
        JudgeNet(by_trains={5: (1.5, 0.0)})


def test_tuning_plays_the_grid_keeps_the_best_per_level_and_resumes(tmp_path):
    from sb3_flatland.training.judge import best_setting
    from sb3_flatland.training.judge_tuning import JudgeTuning, TuningConfig

    warnings.simplefilter("ignore")
    judge = save_judge(JudgeNet(), tmp_path / "a.judge")  # untrained: its probabilities are about 0.5
    config = TuningConfig(str(judge), levels=("0", "1"), validation_seeds=1, thresholds=(0.0, 0.9),
                          margins=(0.0, 1.0))
    assert config.settings == [(0.0, 0.0), (0.0, 1.0), (0.9, 0.0)]  # margin 1, the rule, is played once
    out = tmp_path / "tuning"
    tuned = JudgeTuning(config, out, progress=False, command="test").run()
    rows = (out / "episodes.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * 3
    scores = JudgeTuning(config, out).scores()
    # Threshold 0.9 holds every train (nothing arrives); threshold 0, margin 0 releases every one, as the greedy
    # dispatcher does, whose own episode repeats its success.
    for level in ("0", "1"):
        assert scores[level][(0.9, 0.0)]["success_rate"] == 0.0 and scores[level][(0.9, 0.0)]["cancelled_rate"] == 1.0
        greedy = evaluate_episode(make_controller("greedy"), level, 900, options=config.options)
        assert scores[level][(0.0, 0.0)]["success_rate"] == pytest.approx(greedy.metrics.success_rate)
    net = load_judge(tuned)[0]
    assert net.by_trains == {7: best_setting({tm: s["success_rate"] for tm, s in scores["0"].items()}),
                             10: best_setting({tm: s["success_rate"] for tm, s in scores["1"].items()})}
    assert "**" in (out / "settings.md").read_text() and (out / "settings.png").stat().st_size > 0
    # Interrupted after its fifth episode: the rerun plays the sixth only.
    (out / "episodes.csv").write_text("\n".join(rows[:-1]) + "\n")
    assert len(JudgeTuning(config, out).tasks()) == 1
    JudgeTuning(config, out, progress=False).run()
    assert len((out / "episodes.csv").read_text().strip().splitlines()) == 1 + 2 * 3
    with pytest.raises(ResultsFileError, match="another run"):
        JudgeTuning(TuningConfig(str(judge), levels=("0",), validation_seeds=1), out, progress=False).run()


def test_tuning_refuses_what_it_cannot_tune(tmp_path, capsys):
    from sb3_flatland.commands.tune_judge import main
    from sb3_flatland.training.judge_tuning import TuningConfig

    judge = str(save_judge(JudgeNet(), tmp_path / "a.judge"))
    with pytest.raises(ValueError, match="counts must differ"):
        TuningConfig(judge, levels=("3", "3-fractional"))
    with pytest.raises(ValueError, match="margins"):
        TuningConfig(judge, margins=(1.5,))
    with pytest.raises(PartnerModelError):
        TuningConfig(str(tmp_path / "missing.judge"))
    with pytest.raises(UnknownNameError, match="routing partner"):
        TuningConfig(judge, router="nope")
    with pytest.raises(SystemExit) as exit_:
        main(["--judge", str(tmp_path / "missing.judge"), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and len(err) == 1 and "not a saved judge" in err[0]
