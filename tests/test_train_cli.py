"""scripts/train_sb3.py: a tiny end-to-end run, the run folder layout, resume, and one-line errors for bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_flatland.evaluation import read_records

ROOT = Path(__file__).resolve().parent.parent
TRAIN = ROOT / "scripts" / "train_sb3.py"


#: A tiny joint network (the timestep view's clones in these tests).
JOINT_TINY = {"embed_dim": 8, "n_heads": 2, "n_rounds": 1, "use_edges": True}


def run(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TRAIN), *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


@pytest.fixture(scope="module")
def tiny_conf(tmp_path_factory) -> Path:
    conf = yaml.safe_load((ROOT / "zoo_configs" / "maskable_ppo.yml").read_text())
    for section in conf.values():
        section.update(n_steps=64, batch_size=32, n_epochs=1, eval_freq=128, checkpoint_freq=128, critic_warmup=0)
    conf["routing"]["policy_kwargs"] = {"net_arch": [8]}
    conf["timestep"]["policy_kwargs"] = JOINT_TINY
    conf["timestep"]["env_kwargs"]["n_slots"] = 7
    conf["routing"]["warm_start"] = {"episodes": 2, "iterations": 1, "validation_seeds": 1,
                                     "bc": {"epochs": 2, "batch_size": 64, "class_weight": "none"}}
    path = tmp_path_factory.mktemp("conf") / "tiny.yml"
    path.write_text(yaml.safe_dump(conf))
    return path


def test_tiny_routing_run_folder_and_resume(tmp_path, tiny_conf):
    res = run("--view", "routing", "--level", "0", "--timesteps", "256", "--conf", str(tiny_conf),
              "--log-root", str(tmp_path), "--eval-seeds", "2", "--eval-workers", "1", "--no-progress")
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "maskable_ppo" / "routing_1"
    for name in ("model.zip", "best_model.zip", "config.yml", "command.txt", "evaluation.csv", "evaluation.md", "evaluation.png"):
        assert (run_dir / name).exists(), name
    assert list((run_dir / "checkpoints").glob("model_*_steps.zip"))
    assert list((run_dir / "tb").rglob("events.out.tfevents*"))
    md = (run_dir / "evaluation.md").read_text()
    assert "greedy+greedy" in md and f"greedy+{run_dir / 'best_model.zip'}" in md
    assert yaml.safe_load((run_dir / "config.yml").read_text())["args"]["view"] == "routing"
    with np.load(run_dir / "evaluations.npz") as log:
        first_evals = log["timesteps"].tolist()
    assert first_evals
    from sb3_flatland.training.sb3 import checkpoint_decision_set

    assert checkpoint_decision_set(run_dir / "best_model.zip") == "signals"  # recorded in the model file
    res = run("--resume", str(run_dir), "--decision-set", "every_cell", "--no-progress")
    assert res.returncode == 2 and "pass --decision-set signals to continue it" in res.stderr
    # Resume the same run to a larger budget: the folder is reused and training continues.
    res = run("--resume", str(run_dir), "--timesteps", "384", "--eval-seeds", "2", "--eval-workers", "1", "--no-progress")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "resuming" in res.stdout and "at 256 timesteps" in res.stdout  # from the end of the first session
    # The validation curve goes on from the first session's evaluations.
    with np.load(run_dir / "evaluations.npz") as log:
        assert log["timesteps"].tolist()[: len(first_evals)] == first_evals and len(log["timesteps"]) > len(first_evals)
    # The trained model changed, so its evaluation rows were redone (now after the kept partner rows).
    records = read_records(run_dir / "evaluation.csv")
    trained = f"greedy+{run_dir / 'best_model.zip'}"
    assert [(r["controller"], r["seed"]) for r in records] == [("greedy+greedy", 0), ("greedy+greedy", 1), (trained, 0), (trained, 1)]
    assert len((run_dir / "command.txt").read_text().strip().splitlines()) == 2
    assert not (tmp_path / "maskable_ppo" / "routing_2").exists()


@pytest.mark.parametrize("args, needle", [
    (["--view", "scheduling"], "unknown view 'scheduling'"),
    (["--algo", "dqn"], "unknown algo 'dqn'"),
    (["--view", "dispatch", "--partner", "nope"], "unknown routing partner 'nope'"),
    (["--view", "routing", "--partner", "missing.zip"], "does not exist"),
    (["--view", "monolithic", "--partner", "greedy"], "takes no --partner"),
    (["--conf", "missing.yml"], "does not exist"),
    (["--resume", "no/such/run"], "neither a run folder nor a checkpoint"),
    (["--timesteps", "0"], "must be >= 1"),
    (["--decision-set", "junctions"], "unknown decision set 'junctions'"),
    (["--view", "dispatch", "--mapf-layout", "plan"], "the dispatch view has no MAPF layout"),
    (["--view", "routing", "--mapf-layout", "plans"], "unknown mapf_layout 'plans'"),
])
def test_bad_input_is_one_line_exit_2(args, needle, tmp_path, capsys):
    # In this process: the refusals exit before any work, and an interpreter start per case was most of the time.
    from sb3_flatland.commands.train_sb3 import main

    try:
        code = main([*args, "--log-root", str(tmp_path)])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err
    assert not (tmp_path / "maskable_ppo").exists() or not any((tmp_path / "maskable_ppo").iterdir())


def test_a_checkpoint_of_another_decision_set_is_not_continued(tmp_path, init_models):
    import shutil

    ckpt = tmp_path / "old.zip"
    shutil.copyfile(init_models["decision_points"], ckpt)  # a routing model saved under the paper's set
    res = run("--resume", str(ckpt), "--log-root", str(tmp_path))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "trained under decision set 'decision_points', not 'signals'" in lines[0], res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.zip"]  # nothing written


def test_unknown_config_key_and_wrong_view_model(tmp_path, tiny_conf, init_models):
    bad = yaml.safe_load(tiny_conf.read_text())
    bad["routing"]["learning_rat"] = 0.1
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(bad))
    res = run("--conf", str(path), "--log-root", str(tmp_path))
    assert res.returncode == 2 and "MaskablePPO does not know 'learning_rat'" in res.stderr
    # A routing model is not a routing view's partner (that needs a dispatcher).
    res = run("--view", "routing", "--partner", str(init_models["routing"]), "--log-root", str(tmp_path))
    assert res.returncode == 2 and "is a model of the routing view, not of the dispatch view" in res.stderr


@pytest.mark.parametrize("conf", ["maskable_ppo.yml", "maskable_ppo_paper.yml", "ppo.yml"])
def test_shipped_configs_load_for_every_view(conf):
    from sb3_flatland.training.sb3 import load_hyperparams

    algo = "ppo" if conf == "ppo.yml" else "maskable_ppo"
    views = ("routing", "dispatch", "monolithic") + (("timestep",) if conf == "maskable_ppo.yml" else ())
    for view in views:
        hp = load_hyperparams(ROOT / "zoo_configs" / conf, view, algo)
        assert hp.n_timesteps > 0 and hp.n_envs >= 1


def test_ppo_without_masks_runs(tmp_path, tiny_conf):
    res = run("--algo", "ppo", "--view", "routing", "--level", "0", "--timesteps", "128", "--conf", str(tiny_conf),
              "--log-root", str(tmp_path), "--eval-seeds", "1", "--eval-workers", "1", "--no-progress")
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "ppo" / "routing_1" / "evaluation.md").exists()


def test_tree_lstm_config_builds_a_tree_lstm_policy_on_the_monolithic_view():
    from sb3_flatland.envs.monolithic import MonolithicView
    from sb3_flatland.nets.tree_lstm import TreeLSTMExtractor
    from sb3_flatland.training.sb3 import algo_class, apply_action_prior, load_hyperparams

    hp = load_hyperparams(ROOT / "zoo_configs" / "maskable_ppo_tree_lstm.yml", "monolithic", "maskable_ppo")
    env = MonolithicView(level="0", **hp.env_kwargs)
    model = algo_class("maskable_ppo")(hp.policy, env, seed=0, device="cpu", **hp.algo_kwargs)
    bias_before = model.policy.action_net.bias.detach().clone()
    apply_action_prior(model, hp.action_prior)
    assert isinstance(model.policy.features_extractor, TreeLSTMExtractor)
    # The prior lands on MOVE_FORWARD (index 2) only.
    delta = (model.policy.action_net.bias.detach() - bias_before).tolist()
    assert delta == pytest.approx([0.0, 0.0, 2.0, 0.0, 0.0])


def test_termination_keeps_a_checkpoint_to_resume_from(tmp_path, tiny_conf):
    import signal
    import time

    from sb3_flatland.training.sb3 import latest_checkpoint

    cmd = [sys.executable, str(TRAIN), "--view", "routing", "--level", "0", "--timesteps", "1000000", "--conf", str(tiny_conf),
           "--log-root", str(tmp_path), "--no-progress"]
    # The child starts with SIGTERM and SIGINT blocked, as a supervisor may start a job: the script must still stop.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            preexec_fn=lambda: signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT}))
    run_dir = tmp_path / "maskable_ppo" / "routing_1"
    deadline = time.time() + 120
    while not (run_dir / "tb").exists() and time.time() < deadline:  # learn() has started
        time.sleep(0.2)
    time.sleep(2.0)
    # SIGTERM, not SIGINT: a shell running the suite in the background may start us with SIGINT ignored.
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()  # never leave a 1M-step training running behind the rest of the suite
        proc.communicate()
        pytest.fail("train_sb3.py did not stop within 120 s of SIGTERM")
    assert proc.returncode == 130, err[-2000:]
    assert "--resume" in err
    ckpt = latest_checkpoint(run_dir)
    assert ckpt is not None and int(ckpt.stem.split("_")[1]) > 0


def test_a_run_keeps_its_decision_set_when_resumed(tmp_path, tiny_conf):
    from sb3_flatland.training.sb3 import checkpoint_decision_set

    common = ("--eval-seeds", "1", "--eval-workers", "1", "--no-progress")
    res = run("--view", "routing", "--level", "0", "--timesteps", "128", "--decision-set", "decision_points",
              "--conf", str(tiny_conf), "--log-root", str(tmp_path), *common)
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "maskable_ppo" / "routing_1"
    assert "decision set decision_points" in (run_dir / "evaluation.md").read_text()
    res = run("--resume", str(run_dir), "--timesteps", "192", *common)  # no --decision-set: the run's own
    assert res.returncode == 0, res.stderr[-2000:]
    assert checkpoint_decision_set(run_dir / "model.zip") == "decision_points"
    rows = read_records(run_dir / "evaluation.csv")
    assert {r["controller"].rsplit("@", 1)[-1] for r in rows} == {"decision_points"}


#: A dispatch network small enough for a test (the MADS extractor's own embed_dim/net_arch, then the policy's).
TINY_MADS = {"features_extractor": "mads", "features_extractor_kwargs": {"embed_dim": 8, "net_arch": [8]}, "net_arch": [8]}


@pytest.fixture(scope="module")
def init_models(tmp_path_factory) -> dict[str, Path]:
    """Saved clones to start from: the tiny_conf routing network, and models --init must refuse."""
    import torch

    from sb3_flatland.training.bc import new_model, save_model

    d = tmp_path_factory.mktemp("init")
    routing = new_model("routing", "MlpPolicy", {"net_arch": [8]})
    # Weights no fresh policy starts with, whatever its seed: a run that ignored --init cannot match them.
    with torch.no_grad():
        for p in routing.policy.parameters():
            p.add_(0.25)
    junk = d / "junk.zip"
    junk.write_text("not a model")
    return {
        "routing": save_model(routing, d / "routing.zip"),
        "wide": save_model(new_model("routing", "MlpPolicy", {"net_arch": [16]}), d / "wide.zip"),
        "dispatch": save_model(new_model("dispatch", "MultiInputPolicy", TINY_MADS), d / "dispatch.zip"),
        "decision_points": save_model(new_model("routing", "MlpPolicy", {"net_arch": [8]}, decision_set="decision_points"),
                                      d / "decision_points.zip"),
        "junk": junk,
        "missing": d / "missing.zip",
    }


def _policy_weights(path: Path) -> dict:
    from stable_baselines3.common.save_util import load_from_zip_file

    return load_from_zip_file(path, device="cpu")[1]["policy"]


def test_init_starts_a_run_from_the_saved_policy(tmp_path, tiny_conf, init_models):
    import torch

    init = init_models["routing"]
    common = ("--eval-seeds", "1", "--eval-workers", "1", "--no-progress")
    res = run("--view", "routing", "--level", "0", "--timesteps", "256", "--init", str(init), "--conf", str(tiny_conf),
              "--log-root", str(tmp_path), *common)
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "maskable_ppo" / "routing_1"
    assert f"starting from the policy of {init}" in res.stdout
    assert yaml.safe_load((run_dir / "config.yml").read_text())["args"]["init"] == str(init)
    want = _policy_weights(init)
    # The checkpoint at 128 decisions is saved at the last step of the first rollout, before any gradient
    # step: exactly the init's weights (so no action_prior was added to the action head either).
    first = _policy_weights(run_dir / "checkpoints" / "model_128_steps.zip")
    assert first.keys() == want.keys()
    assert [k for k in want if not torch.equal(first[k], want[k])] == []
    # ...and PPO trained on from there.
    final = _policy_weights(run_dir / "model.zip")
    assert any(not torch.equal(final[k], want[k]) for k in want)
    # A resumed run continues its checkpoint (not the init again) and keeps the record of where it started.
    res = run("--resume", str(run_dir), "--timesteps", "384", *common)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "at 256 timesteps" in res.stdout and "starting from" not in res.stdout
    assert yaml.safe_load((run_dir / "config.yml").read_text())["args"]["init"] == str(init)


@pytest.mark.parametrize("which, needle", [
    ("dispatch", "is a model of the dispatch view, not of the routing view"),
    ("wide", "the network of {path!r} does not match the config's policy_kwargs; size mismatch for"),
    ("decision_points", "was trained under decision set 'decision_points', not 'signals'"),
    ("junk", "is not a Stable-Baselines3 model"),
    ("missing", "does not exist"),
])
def test_init_refuses_a_model_of_another_view_network_or_decision_set(which, needle, tmp_path, tiny_conf, init_models):
    path = init_models[which]
    res = run("--view", "routing", "--level", "0", "--timesteps", "64", "--init", str(path), "--conf", str(tiny_conf),
              "--log-root", str(tmp_path), "--no-progress")
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle.format(path=str(path)) in lines[0], res.stderr
    assert not (tmp_path / "maskable_ppo").exists() or not any((tmp_path / "maskable_ppo").iterdir())  # no run folder


def test_init_and_resume_do_not_combine(tmp_path, init_models):
    res = run("--init", str(init_models["routing"]), "--resume", str(tmp_path), "--log-root", str(tmp_path))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and "cannot be combined with --resume" in lines[0], res.stderr


def test_init_with_an_expert_clones_it_first_and_evaluates_the_clone(tmp_path, tiny_conf):
    import torch

    res = run("--view", "routing", "--level", "0", "--timesteps", "256", "--init", "pp_decisions", "--conf", str(tiny_conf),
              "--log-root", str(tmp_path), "--eval-seeds", "1", "--eval-workers", "1", "--no-progress")
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "maskable_ppo" / "routing_1"
    clone = run_dir / "warm_start" / "routing.zip"
    assert "warm start: cloning pp_decisions behind greedy" in res.stdout and clone.is_file()
    # The clone was made behind the run's partner (the greedy dispatcher) on the run's level, in the config's network.
    section = yaml.safe_load((run_dir / "warm_start" / "config.yml").read_text())["section"]
    assert (section["learn"], section["drivers"], section["expert"], section["levels"]) == (
        ["routing"], {"dispatch": "greedy"}, "pp_decisions", [0])
    assert section["networks"]["routing"] == {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": [8]}}
    want = _policy_weights(clone)
    first = _policy_weights(run_dir / "checkpoints" / "model_128_steps.zip")
    assert [k for k in want if not torch.equal(first[k], want[k])] == []
    # The final table has the trained agent, the clone it started from, and greedy routing.
    names = {r["controller"] for r in read_records(run_dir / "evaluation.csv")}
    assert names == {f"greedy+{run_dir / 'best_model.zip'}", f"greedy+{clone}", "greedy+greedy"}


def test_init_with_an_expert_refuses_the_monolithic_view(tmp_path, tiny_conf):
    res = run("--view", "monolithic", "--level", "0", "--init", "pp_decisions", "--conf", str(tiny_conf),
              "--log-root", str(tmp_path), "--no-progress")
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and "the monolithic view has no imitation warm start" in lines[0], res.stderr
    assert not (tmp_path / "maskable_ppo").exists()


def test_critic_warmup_trains_only_the_value_function():
    import torch
    from sb3_contrib import MaskablePPO

    from sb3_flatland.envs import RoutingView
    from sb3_flatland.training.sb3 import critic_warmup_callback

    model = MaskablePPO("MlpPolicy", RoutingView(level="0", partner="greedy"), n_steps=64, batch_size=32, n_epochs=2,
                        seed=0, device="cpu", policy_kwargs={"net_arch": [8]})
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}

    def changed() -> set:
        return {k for k, v in model.policy.state_dict().items() if not torch.equal(v, before[k])}

    model.learn(128, callback=critic_warmup_callback(192))  # two updates (after 64 and 128 decisions), both within it
    # The actor (policy branch and action head) is as it started; the critic trained.
    assert changed() and all(k.startswith(("mlp_extractor.value_net", "value_net")) for k in changed()), sorted(changed())
    model.learn(64, callback=critic_warmup_callback(192), reset_num_timesteps=False)  # the update at 192: both train
    assert any(k.startswith(("mlp_extractor.policy_net", "action_net")) for k in changed())


def test_schedules_and_validation_episodes_in_a_config(tmp_path, tiny_conf):
    from sb3_flatland.training.sb3 import ConfigError, LinearSchedule, load_hyperparams

    conf = yaml.safe_load(tiny_conf.read_text())
    conf["routing"].update(learning_rate="lin_1.0e-3", eval_episodes=25)
    path = tmp_path / "lin.yml"
    path.write_text(yaml.safe_dump(conf))
    hp = load_hyperparams(path, "routing", "maskable_ppo")
    lr = hp.algo_kwargs["learning_rate"]
    assert isinstance(lr, LinearSchedule) and (lr(1.0), lr(0.5), lr(0.0)) == (1e-3, 5e-4, 0.0)
    assert hp.eval_episodes == 25
    for key, value, needle in (("learning_rate", "fast", "'fast' is neither a number nor a schedule lin_X"),
                               ("eval_episodes", 0, "eval_episodes=0 must be between 1 and 100")):
        conf["routing"][key] = value
        path.write_text(yaml.safe_dump(conf))
        with pytest.raises(ConfigError, match=needle):
            load_hyperparams(path, "routing", "maskable_ppo")
        conf["routing"].update(learning_rate=1e-3, eval_episodes=10)


def test_a_timestep_run_fine_tunes_a_joint_clone(tmp_path, tiny_conf):
    import torch

    from sb3_flatland.training.bc import new_model, save_model

    init = save_model(new_model("timestep", "JointPolicy", {**JOINT_TINY, "n_slots": 7}, mapf_layout="look_through"),
                      tmp_path / "clone.zip")
    res = run("--view", "timestep", "--level", "0", "--timesteps", "256", "--init", str(init), "--conf", str(tiny_conf),
              "--log-root", str(tmp_path), "--eval-seeds", "1", "--eval-workers", "1", "--no-progress")
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "maskable_ppo" / "timestep_1"
    assert f"starting from the policy of {init}" in res.stdout
    want = _policy_weights(init)
    first = _policy_weights(run_dir / "checkpoints" / "model_128_steps.zip")
    assert [k for k in want if not torch.equal(first[k], want[k])] == []
    final = _policy_weights(run_dir / "model.zip")
    assert any(not torch.equal(final[k], want[k]) for k in want)
    # The final evaluation compares the fine-tuned model, its clone and greedy (the timestep view has no partner).
    trained = run_dir / ("best_model.zip" if (run_dir / "best_model.zip").exists() else "model.zip")
    assert {r["controller"] for r in read_records(run_dir / "evaluation.csv")} == {str(trained), str(init), "greedy"}
    res = run("--view", "timestep", "--level", "0", "--partner", "greedy", "--conf", str(tiny_conf), "--log-root", str(tmp_path))
    assert res.returncode == 2 and "takes no --partner" in res.stderr


def test_critic_warmup_of_the_joint_policy_freezes_the_graph_extractor_and_the_heads():
    import torch
    from sb3_contrib import MaskablePPO

    from sb3_flatland.envs import TimestepView
    from sb3_flatland.nets.joint import JointPolicy
    from sb3_flatland.training.sb3 import critic_warmup_callback

    model = MaskablePPO(JointPolicy, TimestepView(level="0", n_slots=7), n_steps=32, batch_size=16, n_epochs=1, seed=0,
                        device="cpu", policy_kwargs=JOINT_TINY)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(32, callback=critic_warmup_callback(64))
    changed = {k for k, v in model.policy.state_dict().items() if not torch.equal(v, before[k])}
    assert changed and all(k.startswith(("mlp_extractor.value", "value_net")) for k in changed), sorted(changed)


def test_the_shield_option_reaches_every_env_the_warm_start_and_the_evaluation(tmp_path):
    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.training.experiment import RESUMED_SETTINGS, SB3Run

    conf = str(ROOT / "zoo_configs" / "maskable_ppo.yml")
    run = SB3Run(view="routing", level=0, shield=True, init="greedy", conf=conf, log_root=str(tmp_path))
    run.check()
    run.setup()
    assert run.options_ == SimOptions(shield=True) and run.env_kwargs["shield"] is True
    assert run.view_cls(**run.env_kwargs).options == SimOptions(shield=True)
    assert (run.warm_section["decision_set"], run.warm_section["shield"]) == ("signals", True)
    assert "shield" in RESUMED_SETTINGS and run.settings()["shield"] is True
    plain = SB3Run(view="routing", level=0, conf=conf, log_root=str(tmp_path))
    plain.setup()
    assert plain.options_ == SimOptions() and "shield" not in plain.env_kwargs
    fractional = SB3Run(view="routing", level="0-fractional", conf=conf, log_root=str(tmp_path))  # --speed-profile
    fractional.setup()
    assert fractional.level_.name == "0-fractional" and len(fractional.level_.speeds) == 4
    assert fractional.view_cls(**fractional.env_kwargs).level == fractional.level_
