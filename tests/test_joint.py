"""The joint student: its network (per-train heads, attention across trains), the timestep view, the timestep
layer's shards, behavioural cloning into the joint policy and MaskablePPO fine-tuning from it."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from sb3_flatland.errors import EpisodeFinishedError, InvalidActionError, InvalidNetConfigError, UnknownNameError
from sb3_flatland.levels import get_level
from sb3_flatland.observations.conflict_graph import NODE_FEATURES, conflict_graph_space
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.simulator import Simulator

TINY = {"embed_dim": 16, "n_heads": 2, "n_rounds": 1}


def random_graph(n_slots=5, k=3, seed=0, present=4):
    space = conflict_graph_space(n_slots, k)
    rng = np.random.default_rng(seed)
    obs = {key: rng.uniform(-1, 1, s.shape).astype(np.float32) for key, s in space.spaces.items() if s.dtype == np.float32}
    obs["node_mask"] = (np.arange(n_slots) < present).astype(np.float32)
    obs["nbr_mask"] = (rng.random((n_slots, k)) < 0.6).astype(np.float32) * obs["node_mask"][:, None]
    obs["nbr_index"] = rng.integers(0, present, (n_slots, k))
    kind = [n for n, _ in NODE_FEATURES].index("pending_dispatch")
    obs["nodes"][:, kind: kind + 3] = np.eye(3, dtype=np.float32)[rng.integers(0, 3, n_slots)]
    return space, obs


def _tensor(obs):
    return {k: torch.as_tensor(v)[None].float() for k, v in obs.items()}


@pytest.mark.parametrize("use_edges", [True, False])
def test_attention_across_trains_is_equivariant_to_the_order_of_the_slots(use_edges):
    from sb3_flatland.nets.joint import JointGraphExtractor

    torch.manual_seed(0)
    space, obs = random_graph(present=5)
    net = JointGraphExtractor(space, embed_dim=8, n_heads=2, n_rounds=2, use_edges=use_edges).eval()
    perm = np.array([3, 0, 4, 1, 2])
    inv = np.argsort(perm)
    permuted = {k: v[perm] for k, v in obs.items()}
    permuted["nbr_index"] = inv[obs["nbr_index"][perm]]
    with torch.no_grad():
        out = net(_tensor(obs)).view(5, -1)
        out_p = net(_tensor(permuted)).view(5, -1)
    torch.testing.assert_close(out_p, out[perm], atol=1e-5, rtol=1e-5)


def test_edges_change_the_embeddings_only_with_use_edges():
    from sb3_flatland.nets.joint import JointGraphExtractor

    torch.manual_seed(0)
    space, obs = random_graph()
    other = dict(obs, nbr_attr=obs["nbr_attr"] * -1)
    for use_edges, differs in ((True, True), (False, False)):
        net = JointGraphExtractor(space, embed_dim=8, n_heads=2, use_edges=use_edges).eval()
        with torch.no_grad():
            a, b = net(_tensor(obs)), net(_tensor(other))
        assert (not torch.allclose(a, b)) == differs


def test_the_per_train_heads_give_each_slot_its_own_logits_from_its_layer():
    from sb3_flatland.nets.joint import PerTrainHeads

    torch.manual_seed(0)
    heads = PerTrainHeads(n_slots=3, embed_dim=4)
    h = torch.randn(1, 3, 4)
    h[0, 2] = h[0, 0]  # slots 0 and 2: the same features
    kinds = torch.tensor([[[1, 0, 0, 1], [0, 1, 0, 1], [0, 1, 0, 1]]], dtype=torch.float32)  # dispatch, routing, routing
    logits = heads(torch.cat([h, kinds], dim=-1).flatten(1)).view(3, 3)
    with torch.no_grad():
        torch.testing.assert_close(logits[0, :2], heads.mads(h[0, 0]))
        assert logits[0, 2] == 0.0  # the third action of a dispatch decision (masked) gets a constant
        torch.testing.assert_close(logits[1], heads.mapf(h[0, 1]))
        torch.testing.assert_close(logits[2], heads.mapf(h[0, 0]))  # same features, the MAPF head: its own logits
    assert not torch.allclose(logits[1], logits[2])


def test_the_value_pools_only_present_trains():
    from sb3_flatland.nets.joint import JointLatent

    torch.manual_seed(0)
    latent = JointLatent(n_slots=3, embed_dim=2, value_dim=4)
    x = torch.randn(1, 3, 6)
    x[..., -1] = torch.tensor([1.0, 1.0, 0.0])
    y = x.clone()
    y[0, 2, :2] = 100.0  # an absent slot's embedding does not count
    torch.testing.assert_close(latent.forward_critic(x.flatten(1)), latent.forward_critic(y.flatten(1)))


def test_bad_network_settings_raise():
    from sb3_flatland.nets.joint import JointGraphExtractor, JointPolicy

    space, _ = random_graph()
    with pytest.raises(InvalidNetConfigError, match="multiple"):
        JointGraphExtractor(space, embed_dim=10, n_heads=4)
    with pytest.raises(InvalidNetConfigError, match=">= 1"):
        JointGraphExtractor(space, n_rounds=0)
    with pytest.raises(InvalidNetConfigError, match="MultiDiscrete"):
        JointPolicy(space, gym.spaces.Discrete(3), lambda _: 1e-3)


# ------------------------------------------------------------------------------------------------- the view
def test_the_timestep_view_masks_exactly_the_pending_decisions_and_passes_the_env_checkers():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env

    from sb3_flatland.envs import TimestepView

    env = TimestepView(level=0, n_slots=7)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    seen = 0
    for _ in range(40):
        masks = env.action_masks().reshape(7, 3)
        pending = {d.handle: d for d in env._queue}
        assert sorted(pending) == info["handles"]
        for slot in range(7):
            d = pending.get(slot)
            want = [True, False, False] if d is None else list(d.mask) + [False] * (3 - len(d.mask))
            assert masks[slot].tolist() == want
        seen += len(pending)
        obs, _, term, _, info = env.step(masks.argmax(axis=1))
        if term:
            break
    assert seen > 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(TimestepView(level=0, n_slots=7, masked_action="default"))
        gym_check(TimestepView(level=0, n_slots=7, masked_action="default"), skip_render_check=True)
    assert gym.make("sb3_flatland/Timestep-v0", level=0).unwrapped.n_slots == 80


def test_the_timestep_view_refuses_bad_actions_and_too_few_slots():
    from sb3_flatland.envs import TimestepView
    from sb3_flatland.observations.conflict_graph import ConflictGraphError

    env = TimestepView(level=0, n_slots=7)
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="7 integers"):
        env.step(np.zeros(3, dtype=np.int64))
    d = env._queue[0]
    bad = np.zeros(7, dtype=np.int64)
    bad[d.handle] = 2  # a dispatch decision has no third action
    with pytest.raises(InvalidActionError, match=f"train {d.handle}"):
        env.step(bad)
    with pytest.raises(ConflictGraphError, match="n_slots=5"):
        TimestepView(level=0, n_slots=5)
    while True:
        _, _, term, _, _ = env.step(env.action_masks().reshape(7, 3).argmax(axis=1))
        if term:
            break
    with pytest.raises(EpisodeFinishedError):
        env.step(np.zeros(7, dtype=np.int64))


# ------------------------------------------------------------------------------- shards, cloning, fine-tuning
@pytest.fixture(scope="module")
def timestep_shards(tmp_path_factory):
    from sb3_flatland.training.trajectories import EpisodeTask, collect

    out = tmp_path_factory.mktemp("timestep_shards")
    tasks = [EpisodeTask(get_level(0), s, record=("timestep",), drivers=(("timestep", "expert"),)) for s in (1000, 1001)]
    summary = collect(tasks, out, progress=False)
    assert summary["episodes"] == 2
    return out


def test_timestep_shards_hold_one_row_per_timestep_with_the_experts_labels(timestep_shards):
    from sb3_flatland.training.trajectories import load_timestep_dataset, read_shard

    arrays, meta = read_shard(sorted(timestep_shards.glob("*.npz"))[0])
    assert meta["format_version"] == 2 and meta["record"] == ["timestep"]
    n, S = arrays["timestep__pending"].shape
    assert S == 7 and arrays["timestep__obs__nodes"].shape[:2] == (n, 7)
    assert (np.diff(arrays["timestep__timestep"]) > 0).all()  # one row per timestep
    # The expert drove: every carried-out answer is its label, and each is allowed by the slot's mask.
    np.testing.assert_array_equal(arrays["timestep__action"], arrays["timestep__expert_action"])
    m = arrays["timestep__mask"]
    assert np.take_along_axis(m, arrays["timestep__expert_action"][..., None], axis=2).all()
    assert (arrays["timestep__kind"][~arrays["timestep__pending"]] == 2).all()
    data = load_timestep_dataset([timestep_shards], n_slots=9)
    assert data.n_slots == 9 and data.obs["nodes"].shape[1:] == (9, len(NODE_FEATURES))
    assert not data.pending[:, 7:].any() and data.mask[:, 7:].tolist() == [[[True, False, False]] * 2] * len(data)
    assert data.informative().any(axis=1).all()  # rows without a choice are dropped


def test_timestep_datasets_refuse_too_few_slots_and_the_other_layers_loader(timestep_shards):
    from sb3_flatland.training.trajectories import DatasetError, load_dataset, load_timestep_dataset

    with pytest.raises(DatasetError, match="more than the model's 5 slots"):
        load_timestep_dataset([timestep_shards], n_slots=5)
    with pytest.raises(UnknownNameError, match="load_timestep_dataset"):
        load_dataset([timestep_shards], "timestep")
    with pytest.raises(DatasetError, match="holds no routing"):
        load_dataset([timestep_shards], "routing")


def test_the_timestep_layer_is_recorded_alone():
    from sb3_flatland.training.trajectories import EpisodeTask, check_task

    with pytest.raises(ValueError, match="recorded alone"):
        check_task(EpisodeTask(get_level(0), 1000, record=("timestep", "routing"), drivers=(("timestep", "expert"),)))
    with pytest.raises(ValueError, match="recorded alone"):
        check_task(EpisodeTask(get_level(0), 1000, record=("timestep",)))


def test_a_cloned_joint_model_loads_in_maskable_ppo_drives_an_episode_and_fine_tunes(timestep_shards, tmp_path):
    from sb3_contrib import MaskablePPO

    from sb3_flatland.registry import make_controller
    from sb3_flatland.envs import TimestepView
    from sb3_flatland.evaluation import run_episode
    from sb3_flatland.training.bc import BCConfig, behaviour_clone, new_model, save_model
    from sb3_flatland.training.trajectories import EpisodeTask, collect_episode, load_timestep_dataset

    data = load_timestep_dataset([timestep_shards], n_slots=7)
    model = new_model("timestep", "JointPolicy", {**TINY, "n_slots": 7}, mapf_layout="look_through")
    result = behaviour_clone(model, data, BCConfig(epochs=3, batch_size=16, val_fraction=0.5), progress=False)
    assert len(result.history) >= 1 and result.n_train > 0 and result.n_val > 0
    assert 0.0 <= result.history[-1]["val_accuracy"] <= 1.0
    path = save_model(model, tmp_path / "joint.zip")

    env = TimestepView(level=0, n_slots=7)
    loaded = MaskablePPO.load(path, env=env, n_steps=32, batch_size=16, n_epochs=1)
    assert type(loaded.policy).__name__ == "JointPolicy" and loaded.policy._joint["embed_dim"] == 16
    obs, _ = env.reset(seed=0)
    with torch.no_grad():
        for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values()):
            torch.testing.assert_close(a, b)
    before = {k: v.clone() for k, v in loaded.policy.state_dict().items()}
    loaded.learn(32)
    assert any(not torch.equal(before[k], v) for k, v in loaded.policy.state_dict().items())

    # The saved model is a controller of both layers, and either layer alone beside a heuristic.
    ctrl = make_controller(str(path))
    assert ctrl.view == "timestep" and ctrl.kinds == {DecisionKind.DISPATCH, DecisionKind.ROUTING}
    metrics = run_episode(ctrl, Simulator.from_level(0, 3))
    assert metrics.n_decisions > 0
    mixed = make_controller(f"conflict_aware+{path}")
    assert mixed.router.kinds == {DecisionKind.ROUTING}
    run_episode(mixed, Simulator.from_level(0, 3))
    # As DAgger's student: it drives the episode it is labelled in.
    arrays, meta = collect_episode(EpisodeTask(get_level(0), 1002, record=("timestep",), drivers=(("timestep", str(path)),),
                                               beta=0.0))
    assert meta["drivers"] == {"timestep": str(path)} and arrays["timestep__mask"].shape[0] > 0


def test_a_joint_model_needs_the_datasets_slot_count(timestep_shards):
    from sb3_flatland.training.bc import BCConfigError, behaviour_clone, new_model
    from sb3_flatland.training.trajectories import load_timestep_dataset

    model = new_model("timestep", "JointPolicy", {**TINY, "n_slots": 8})
    with pytest.raises(BCConfigError, match="7 train slots"):
        behaviour_clone(model, load_timestep_dataset([timestep_shards], n_slots=7), progress=False)


def test_a_dagger_stage_of_the_joint_student_takes_no_driver():
    from sb3_flatland.training.dagger import DaggerConfig, DaggerConfigError

    base = {"learn": ["timestep"], "levels": [0], "validation": {"levels": [0], "seeds": 1}}
    cfg = DaggerConfig.from_section(base, "j")
    assert cfg.joint and cfg.n_slots == 80
    with pytest.raises(DaggerConfigError, match="learned alone"):
        DaggerConfig.from_section({**base, "drivers": {"dispatch": "greedy"}}, "j")
    with pytest.raises(DaggerConfigError, match="learned alone"):
        DaggerConfig.from_section({**base, "learn": ["timestep", "routing"]}, "j")
    with pytest.raises(DaggerConfigError, match="guard"):
        DaggerConfig.from_section({**base, "dispatch_guard": True}, "j")
    with pytest.raises(DaggerConfigError, match="only_arrived"):
        DaggerConfig.from_section({**base, "only_arrived": True}, "j")
    with pytest.raises(DaggerConfigError, match="no search expert over itself"):
        DaggerConfig.from_section({**base, "expert": "mcts(4,10):student"}, "j")


# ------------------------------------------------------------------------------------ the decision gate's probe
def test_a_probe_measures_a_joint_student_against_its_expert(timestep_shards, tmp_path):
    from sb3_flatland.analysis.imitation_probe import ProbeError, Student, accuracy
    from sb3_flatland.training.bc import new_model, save_model

    with pytest.raises(ProbeError, match="holds no student"):
        Student.from_run("empty", tmp_path)
    save_model(new_model("timestep", "JointPolicy", {**TINY, "n_slots": 7}), tmp_path / "timestep.zip")
    student = Student.from_run("joint", tmp_path)
    assert student.joint and student.layers == {"timestep": tmp_path / "timestep.zip"}
    # The expert drove these episodes: the answers carried out are its labels, so they agree everywhere.
    carried = accuracy(student, timestep_shards, predict=False)
    assert carried["n"] > 0 and carried["all"] == 1.0
    asked = accuracy(student, timestep_shards, predict=True)  # an untrained network's own answers
    assert asked["n"] == carried["n"] and 0.0 <= asked["all"] < 1.0


def test_a_probe_measures_afresh_when_the_models_levels_or_seeds_change(tmp_path):
    from sb3_flatland.analysis.imitation_probe import Student, probe_work

    run = tmp_path / "run"
    run.mkdir()
    for layer in ("dispatch", "routing"):
        (run / f"{layer}.zip").write_bytes(b"weights")
    student = Student.from_run("a", run)
    key = student.probe_key("pp_decisions", [2, 3], range(900, 910))
    assert key == student.probe_key("pp_decisions", ["2", "3"], list(range(900, 910)))
    others = {student.probe_key("pp_decisions", [2], range(900, 910)), student.probe_key("pp_decisions", [2, 3], range(900, 905)),
              student.probe_key("pp_decisions_full_replan", [2, 3], range(900, 910))}
    assert key not in others and len(others) == 3
    work = probe_work(tmp_path / "work", key)
    (work / "episode.npz").write_bytes(b"collected")
    assert (probe_work(tmp_path / "work", key) / "episode.npz").exists()  # same models: kept
    (run / "routing.zip").write_bytes(b"resumed, new best")
    assert not (probe_work(tmp_path / "work", student.probe_key("pp_decisions", [2, 3], range(900, 910))) / "episode.npz").exists()
    (work / "episode.npz").write_bytes(b"collected")
    (work / "probe_key.txt").unlink()
    assert not (probe_work(tmp_path / "work", key) / "episode.npz").exists()  # unknown provenance: measured afresh


def test_the_probe_script_refuses_bad_arms_with_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "scripts" / "joint_probe.py"
    for arms, message in ((["--arm", "no-equals-sign"], "must be NAME=RUN_DIR"), (["--arm", f"a={tmp_path}"], "holds no student")):
        proc = subprocess.run([sys.executable, str(script), *arms, "--out", str(tmp_path / "out")], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_a_timestep_model_is_fed_the_graph_horizon_it_was_trained_on(tmp_path):
    from sb3_flatland.controllers.policy import PolicyController
    from sb3_flatland.observations.conflict_graph import DEFAULT_HORIZON, GRAPH_HORIZON_ATTR
    from sb3_flatland.training.bc import new_model, save_model

    model = new_model("timestep", "JointPolicy", {**TINY, "n_slots": 7})
    plain = PolicyController.load(save_model(model, tmp_path / "plain.zip"))
    setattr(model, GRAPH_HORIZON_ATTR, 6)
    short = PolicyController.load(save_model(model, tmp_path / "short.zip"))
    sim = Simulator.from_level(0, 3)
    for ctrl, horizon in ((plain, DEFAULT_HORIZON), (short, 6)):
        ctrl.reset(sim)
        assert ctrl.graph_horizon == horizon and ctrl._builder.builder.horizon == horizon
        assert ctrl._builder.builder.k == 8 and ctrl._builder.builder.n_slots == 7  # from the observation space


def test_bad_timestep_recordings_are_refused():
    from sb3_flatland.errors import UnknownNameError as Unknown
    from sb3_flatland.training.trajectories import EpisodeTask, check_task

    with pytest.raises(ValueError, match="without the dispatch guard"):
        check_task(EpisodeTask(get_level(0), 1000, record=("timestep",), drivers=(("timestep", "expert"),), dispatch_guard=True))
    with pytest.raises(ValueError, match="recorded alone"):
        check_task(EpisodeTask(get_level(0), 1000, record=("routing",), drivers=(("timestep", "expert"),)))
    with pytest.raises(Unknown, match="unknown layer 'routeing'"):
        check_task(EpisodeTask(get_level(0), 1000, record=("routing",), drivers=(("routeing", "expert"),)))


def test_the_timestep_view_is_cloned_into_the_joint_policy_only(timestep_shards):
    from sb3_flatland.training.bc import BCConfigError, behaviour_clone, new_model
    from sb3_flatland.training.trajectories import load_timestep_dataset

    model = new_model("timestep", "MultiInputPolicy", {"n_slots": 7})
    with pytest.raises(BCConfigError, match="learned by JointPolicy"):
        behaviour_clone(model, load_timestep_dataset([timestep_shards], n_slots=7), progress=False)
