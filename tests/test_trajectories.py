"""Trajectory collection, the shard format and DAgger's mixture (sb3_flatland.training.trajectories)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.registry import make_controller
from sb3_flatland.controllers.policy import PolicyController
from sb3_flatland.errors import PartnerModelError, UnknownNameError
from sb3_flatland.levels import get_level, make_env
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.training.bc import new_model, save_model
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.training.trajectories import (
    FORMAT_VERSION, DatasetError, EpisodeTask, check_task, collect, collect_episode, episode_tasks, load_dataset, read_shard, write_shard,
)

LEVEL0 = get_level(0)


@pytest.fixture(scope="module")
def tiny_router(tmp_path_factory):
    path = tmp_path_factory.mktemp("models") / "router.zip"
    return save_model(new_model("routing", "MlpPolicy", {"net_arch": [8]}, seed=3), path)


def replay(task: EpisodeTask, arrays: dict) -> Simulator:
    """Play the task's episode again, carrying out the recorded routing actions and dispatching greedily;
    assert that every routing decision comes up exactly where the shard says."""
    sim = Simulator(make_env(task.level, task.seed), options=task.options)
    rows = iter(zip(arrays["routing__handle"].tolist(), arrays["routing__timestep"].tolist(), arrays["routing__action"].tolist()))
    while not sim.done:
        answers = {}
        for d in sim.pending:
            if d.kind == DecisionKind.DISPATCH:
                answers[d.handle] = 0
            else:
                handle, t, action = next(rows)
                assert (handle, t) == (d.handle, sim.elapsed_steps)
                answers[d.handle] = action
        sim.step(answers)
    assert next(rows, None) is None
    return sim


def test_dagger_labels_the_students_states_with_the_experts_actions():
    # Expert: greedy (labels every routing decision Planned). Student: the seeded random router, which
    # stops and deviates. With beta = 0 the student drives and the expert only labels.
    task = EpisodeTask(level=LEVEL0, seed=3, expert="greedy", record=("routing",),
                       drivers=(("dispatch", "expert"), ("routing", "random")), beta=0.0)
    arrays, meta = collect_episode(task)
    expert, taken, mask = arrays["routing__expert_action"], arrays["routing__action"], arrays["routing__mask"]
    assert len(taken) > 20
    assert (expert == 0).all()  # greedy's answer everywhere
    assert (taken != 0).mean() > 0.2  # the random student's answers were carried out, not the expert's
    assert mask[np.arange(len(taken)), taken].all()
    # The recorded decisions are the student's trajectory: replaying its actions meets them one by one.
    sim = replay(task, arrays)
    assert sim.metrics().as_dict()["n_arrived"] == meta["metrics"]["n_arrived"]
    # beta = 1: the expert's answers are carried out; the same states as a plain greedy episode.
    arrays1, _ = collect_episode(EpisodeTask(level=LEVEL0, seed=3, expert="greedy", record=("routing",),
                                             drivers=(("dispatch", "expert"), ("routing", "random")), beta=1.0))
    np.testing.assert_array_equal(arrays1["routing__action"], arrays1["routing__expert_action"])


def test_a_learned_student_drives_with_its_own_deterministic_answers(tiny_router):
    task = EpisodeTask(level=LEVEL0, seed=4, expert="pp_decisions", record=("routing",),
                       drivers=(("dispatch", "expert"), ("routing", str(tiny_router))), beta=0.0)
    arrays, _ = collect_episode(task)
    student = PolicyController.load(tiny_router, view="routing")
    np.testing.assert_array_equal(student.predict(arrays["routing__obs"], arrays["routing__mask"]), arrays["routing__action"])


def test_the_mixture_carries_out_the_experts_answer_with_probability_beta():
    # Greedy expert (always Planned) and the random router as student: at beta the share of Planned answers
    # carried out is beta + (1 - beta) * (the random router's own share).
    def planned_share(beta: float) -> tuple[float, int]:
        arrays, _ = collect_episode(EpisodeTask(level=get_level(1), seed=2, expert="greedy", record=("routing",),
                                                drivers=(("dispatch", "expert"), ("routing", "random")), beta=beta, rng_seed=5))
        return float((arrays["routing__action"] == 0).mean()), len(arrays["routing__action"])

    own, n0 = planned_share(0.0)
    mixed, n5 = planned_share(0.5)
    assert min(n0, n5) > 100 and own < 0.7
    assert abs(mixed - (0.5 + 0.5 * own)) < 0.1
    assert planned_share(1.0)[0] == 1.0


def test_both_layers_recorded_with_the_documented_keys_and_dtypes():
    arrays, meta = collect_episode(EpisodeTask(level=LEVEL0, seed=5, record=("dispatch", "routing")))
    n_r, n_d = len(arrays["routing__handle"]), len(arrays["dispatch__handle"])
    assert arrays["routing__obs"].shape == (n_r, 3, 53) and arrays["routing__obs"].dtype == np.float32
    assert arrays["routing__mask"].shape == (n_r, 3) and arrays["routing__mask"].dtype == bool
    assert arrays["dispatch__mask"].shape == (n_d, 2)
    assert {"dispatch__obs__global", "dispatch__obs__conflicts", "dispatch__obs__active_mask"} <= set(arrays)
    for key in ("expert_action", "action", "handle", "timestep"):
        assert arrays[f"routing__{key}"].dtype == np.int64
    assert meta["format_version"] == FORMAT_VERSION and meta["expert"] == "pp_decisions" and meta["decision_set"] == "signals"
    assert (np.diff(arrays["routing__timestep"]) >= 0).all()


def test_arrived_flags_match_the_episode_and_the_filter_keeps_only_arrived_trains(tmp_path):
    task = EpisodeTask(level=LEVEL0, seed=6, expert="greedy", record=("routing",))
    arrays, meta = collect_episode(task)
    # The same episode played by the greedy controller itself: which trains arrived.
    controller = make_controller("greedy")
    sim = Simulator(make_env(LEVEL0, 6))
    controller.reset(sim)
    while not sim.done:
        sim.step(controller.act(sim, sim.pending))
    arrived = sim.train_states == int(TrainState.DONE)
    assert 0 < arrived.sum() < len(arrived)  # this seed has both kinds
    np.testing.assert_array_equal(arrays["routing__arrived"], arrived[arrays["routing__handle"]])
    write_shard(tmp_path / "a.npz", arrays, meta)
    full = load_dataset([tmp_path], "routing")
    kept = load_dataset([tmp_path], "routing", only_arrived=True)
    assert kept.arrived.all() and len(kept) == int(arrived[full.handle].sum()) < len(full)
    assert set(kept.handle.tolist()) == set(np.flatnonzero(arrived).tolist()) & set(full.handle.tolist())


def test_a_shard_round_trips_exactly_without_pickle(tmp_path):
    arrays, meta = collect_episode(EpisodeTask(level=LEVEL0, seed=7, record=("dispatch", "routing")))
    path = write_shard(tmp_path / "s.npz", arrays, meta)
    with np.load(path, allow_pickle=False) as z:  # no object arrays anywhere
        assert json.loads(str(z["meta"])) == meta
    back, meta_back = read_shard(path)
    assert meta_back == meta and set(back) == set(arrays)
    for k in arrays:
        assert back[k].dtype == arrays[k].dtype
        np.testing.assert_array_equal(back[k], arrays[k])
    ds = load_dataset([path], "dispatch")
    assert isinstance(ds.obs, dict) and len(ds) == len(arrays["dispatch__handle"])
    np.testing.assert_array_equal(ds.obs["conflicts"], arrays["dispatch__obs__conflicts"])


def test_bad_shards_are_refused_with_a_dataset_error(tmp_path):
    arrays, meta = collect_episode(EpisodeTask(level=LEVEL0, seed=8, expert="greedy"))
    good = write_shard(tmp_path / "good.npz", arrays, meta)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DatasetError, match="corrupt or truncated"):
        read_shard(truncated)
    old = write_shard(tmp_path / "old" / "old.npz", arrays, dict(meta, format_version=FORMAT_VERSION + 1))
    with pytest.raises(DatasetError, match="format version"):
        read_shard(old)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(DatasetError, match="no readable meta"):
        read_shard(foreign)
    with pytest.raises(DatasetError, match="does not exist"):
        read_shard(tmp_path / "missing.npz")
    with pytest.raises(DatasetError, match="holds no dispatch decisions"):
        load_dataset([good], "dispatch")
    other_set = write_shard(tmp_path / "mixed" / "b.npz", arrays, dict(meta, decision_set="every_cell"))
    write_shard(tmp_path / "mixed" / "a.npz", arrays, meta)
    with pytest.raises(DatasetError, match="decision sets"):
        load_dataset([other_set.parent], "routing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no dataset shards"):
        load_dataset([tmp_path / "empty"], "routing")


def test_collect_resumes_keeps_shards_and_checks_tasks_first(tmp_path):
    tasks = episode_tasks([0], [11, 12], expert="greedy")
    first = collect(tasks[:1], tmp_path, workers=1, progress=False)
    mtime = (tmp_path / tasks[0].shard_name).stat().st_mtime_ns
    second = collect(tasks, tmp_path, workers=2, progress=False)
    assert first["episodes"] == 1 and second == dict(second, episodes=1, skipped=1)
    assert (tmp_path / tasks[0].shard_name).stat().st_mtime_ns == mtime  # kept, not collected again
    assert sorted(p.name for p in tmp_path.iterdir()) == ["L0_s11.npz", "L0_s12.npz"]  # no temporary file left
    with pytest.raises(UnknownNameError, match="unknown expert"):
        collect(episode_tasks([0], [1], expert="oracle"), tmp_path / "x", progress=False)
    with pytest.raises(PartnerModelError):
        collect(episode_tasks([0], [1], drivers=(("dispatch", "expert"), ("routing", str(tmp_path / "nope.zip")))),
                tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="beta"):
        collect(episode_tasks([0], [1], beta=1.5), tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()  # nothing half-made


def test_shards_carry_the_simulator_options_and_a_dataset_takes_one_set(tmp_path):
    task = EpisodeTask(level=LEVEL0, seed=9, expert="greedy", record=("routing",), options=SimOptions(shield=True))
    arrays, meta = collect_episode(task)
    assert (meta["decision_set"], meta["shield"]) == ("signals", True)
    write_shard(tmp_path / "a" / "shielded.npz", arrays, meta)
    assert len(load_dataset([tmp_path / "a"], "routing", options=SimOptions(shield=True))) == len(arrays["routing__mask"])
    with pytest.raises(DatasetError, match=r"shield settings \['shield'\] \(wanted 'no shield'\)"):
        load_dataset([tmp_path / "a"], "routing", options=SimOptions())
    old = dict(meta)
    del old["shield"]  # a shard from before the shield was stored: collected without it
    write_shard(tmp_path / "a" / "old.npz", arrays, old)
    with pytest.raises(DatasetError, match=r"shield settings \['no shield', 'shield'\]"):
        load_dataset([tmp_path / "a"], "routing")
    with pytest.raises(TypeError, match="options must be a SimOptions"):
        check_task(EpisodeTask(level=LEVEL0, seed=9, options="shield"))
