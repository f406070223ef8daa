"""scripts/tune.py and sb3_flatland.tuning: Optuna studies at toy size on the embedded journal storage."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import optuna
import pytest

from sb3_flatland.tuning.objectives import objective_for
from sb3_flatland.tuning.spaces import TuneError
from sb3_flatland.tuning.study import open_study, storage_for

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "tune.py"
BC_TOY = ("--level", "0", "--val-seeds", "1", "--episodes", "2", "--epochs", "2")
PPO_TOY = ("--level", "0", "--val-seeds", "1", "--timesteps", "256", "--eval-every", "128")


def run(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args, "--root", str(root), "--no-progress"], capture_output=True,
                          text=True, cwd=ROOT, timeout=900)


def run_here(capsys, root: Path, *args: str) -> tuple[int, str]:
    """The command in this process: (exit code, stderr). For the refusals, which exit before any work, an interpreter
    start per case (torch, Flatland, Optuna imported anew) cost most of the test's time."""
    from sb3_flatland.commands.tune import main

    try:
        code = main([*args, "--root", str(root), "--no-progress"])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def trials(root: Path, name: str) -> list[dict]:
    with (root / f"{name}_trials.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def bc_data(tmp_path_factory) -> Path:
    """The fixed BC dataset of the toy studies, collected once (later studies reuse its shards)."""
    root = tmp_path_factory.mktemp("optuna")
    res = run(root, "--target", "mapf", "--sampler", "grid", "--n-trials", "2", "--study-name", "grid", *BC_TOY)
    assert res.returncode == 0, res.stderr[-3000:]
    return root


def test_a_grid_study_and_its_resume(bc_data):
    root = bc_data
    rows = trials(root, "grid")
    assert [r["state"] for r in rows] == ["COMPLETE", "COMPLETE"]
    assert {(r["activation"], r["width"]) for r in rows} <= {(a, str(w)) for a in ("tanh", "relu") for w in (128, 256, 512)}
    assert len({(r["activation"], r["width"]) for r in rows}) == 2  # the grid never repeats a point
    assert all(0.0 <= float(r["value"]) <= 1.0 and float(r["val_loss"]) > 0 for r in rows)
    for suffix in ("history.png", "best.yml", "grid.md", "command.txt", "wall_time.txt"):
        assert (root / f"grid_{suffix}").exists(), suffix
    assert "policy_kwargs" in (root / "grid_best.yml").read_text()
    # The same name and storage resume the study: one more trial, the earlier two kept.
    res = run(root, "--target", "mapf", "--sampler", "grid", "--n-trials", "1", "--study-name", "grid", *BC_TOY)
    assert res.returncode == 0, res.stderr[-3000:]
    again = trials(root, "grid")
    assert [r["number"] for r in again] == ["0", "1", "2"] and again[:2] == rows
    assert len((root / "grid_command.txt").read_text().splitlines()) == 2


def test_a_random_study_of_mads_and_two_workers_on_one_storage(bc_data, tmp_path):
    res = run(tmp_path, "--target", "mads", "--sampler", "random", "--n-trials", "2", "--study-name", "mads_random", *BC_TOY)
    assert res.returncode == 0, res.stderr[-3000:]
    assert [r["state"] for r in trials(tmp_path, "mads_random")] == ["COMPLETE", "COMPLETE"]
    # Two processes share one journal file: four trials, none lost, none duplicated.
    res = run(bc_data, "--target", "mapf", "--sampler", "random", "--n-trials", "4", "--study-name", "shared", "--n-jobs", "2",
              *BC_TOY)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = trials(bc_data, "shared")
    assert sorted(int(r["number"]) for r in rows) == [0, 1, 2, 3] and {r["state"] for r in rows} == {"COMPLETE"}


TOY_PPO_CONF = """
routing:
  n_envs: 1
  action_prior: [1.0, 0.0, 0.0]
  env_kwargs: {reward: {arrival: 2.0}}
  n_steps: 128
  batch_size: 64
  n_epochs: 3
  learning_rate: 1.0e-3
  policy_kwargs: {net_arch: [64, 64]}
"""


def test_a_tpe_study_of_routing_ppo_reports_intermediate_evaluations(tmp_path):
    conf = tmp_path / "ppo.yml"
    conf.write_text(TOY_PPO_CONF)
    res = run(tmp_path, "--target", "routing-ppo", "--sampler", "tpe", "--n-trials", "2", "--study-name", "ppo", *PPO_TOY,
              "--ppo-conf", str(conf))
    assert res.returncode == 0, res.stderr[-3000:]
    rows = trials(tmp_path, "ppo")
    assert len(rows) == 2 and {r["state"] for r in rows} <= {"COMPLETE", "PRUNED"}
    # The first trial is the configuration's own values; the sampler draws what the file leaves out.
    first = rows[0]
    assert (first["n_steps"], first["batch_size"], first["n_epochs"], first["width"]) == ("128", "64", "3", "64")
    assert float(first["learning_rate"]) == 1e-3 and first["enqueued"]
    assert first["state"] == "COMPLETE" and len(first["intermediate"].split(";")) == 2  # evaluated at 128 and 256
    best = (tmp_path / "ppo_best.yml").read_text()
    assert "learning_rate" in best and "net_arch" in best
    best_number = max((r for r in rows if r["state"] == "COMPLETE"), key=lambda r: float(r["value"]))["number"]
    assert (tmp_path / "ppo_best_model.zip").read_bytes() == (tmp_path / "ppo_trials" / f"trial_{best_number}" / "model.zip").read_bytes()
    # --n-trials 0 rewrites the outputs of the study as it is (no trial added, no session time).
    (tmp_path / "ppo_trials.csv").unlink()
    res = run(tmp_path, "--target", "routing-ppo", "--sampler", "tpe", "--n-trials", "0", "--study-name", "ppo", *PPO_TOY,
              "--ppo-conf", str(conf))
    assert res.returncode == 0, res.stderr[-3000:]
    assert trials(tmp_path, "ppo") == rows and len((tmp_path / "ppo_wall_time.txt").read_text().splitlines()) == 1
    # The trials started from the file's action prior: the policy's first answers lean to Planned.
    from sb3_contrib import MaskablePPO

    model = MaskablePPO.load(tmp_path / "ppo_trials" / "trial_0" / "model.zip", device="cpu")
    bias = model.policy.action_net.bias.detach().numpy()
    assert bias[0] > bias[1] + 0.5 and bias[0] > bias[2] + 0.5


def test_the_grid_table_averages_a_cells_seeds_and_the_best_cell_is_the_best_mean(tmp_path):
    from optuna.distributions import CategoricalDistribution

    from sb3_flatland.tuning.spaces import grid_space
    from sb3_flatland.tuning.study import write_outputs

    space = grid_space("mapf", repeats=2)
    dists = {k: CategoricalDistribution(v) for k, v in space.items()}
    study = optuna.create_study(direction="maximize", study_name="toy")
    # (activation, width, seed) -> success; relu 128 has the best single trial, tanh 256 the best mean.
    for (act, width, seed), value in {("relu", 128, 0): 0.9, ("relu", 128, 1): 0.1, ("tanh", 256, 0): 0.6,
                                      ("tanh", 256, 1): 0.7}.items():
        study.add_trial(optuna.trial.create_trial(params={"activation": act, "width": width, "seed": seed}, distributions=dists,
                                                  value=value, user_attrs={"val_loss": 0.5, "git_rev": "abc1234"}))
    write_outputs(study, tmp_path / "toy", "mapf")
    table = (tmp_path / "toy_grid.md").read_text()
    assert "| relu | 0.500 ± 0.566 (loss 0.500, 2 seeds) | - |" in table
    assert "| tanh | - | 0.650 ± 0.071 (loss 0.500, 2 seeds) |" in table
    assert "mean success per activation: relu 0.500 ± 0.566 (2 trials), tanh 0.650 ± 0.071 (2 trials)" in table
    best = (tmp_path / "toy_best.yml").read_text()
    assert best.startswith("# Best cell (tanh, 256)")
    import yaml

    kwargs = yaml.safe_load(best)["routing"]["networks"]["routing"]["policy_kwargs"]
    assert kwargs == {"net_arch": [256, 256], "activation_fn": "tanh"}


def test_a_diverging_trial_is_pruned_not_crashed(bc_data):
    objective = objective_for("mapf", str(bc_data / "nan_trials"), level=0, val_seeds=1,
                              dataset_dir=str(bc_data / "data" / "routing_L0_2"), episodes=2,
                              bc={"epochs": 2, "batch_size": 64, "learning_rate": 1e30, "patience": 3})
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=0))
    study.optimize(objective, n_trials=1, catch=())
    (trial,) = study.trials
    assert trial.state == optuna.trial.TrialState.PRUNED and trial.user_attrs["pruned"].startswith("diverged")


def test_bad_input_is_one_line_and_exit_2(bc_data, tmp_path, capsys):
    for args, match in (
        (("--target", "nope"), "unknown target 'nope'"),
        (("--target", "mapf", "--sampler", "cmaes"), "unknown sampler 'cmaes'"),
        (("--target", "routing-ppo", "--sampler", "grid"), "needs tpe or random"),
        (("--target", "mapf", "--storage", f"sqlite:///{tmp_path}/no/such/dir/x.db"), "cannot open the storage"),
        (("--target", "routing-ppo", "--ppo-conf", str(tmp_path / "none.yml")), "does not exist"),
        (("--target", "routing-ppo", "--repeats", "2"), "--repeats repeats the cells of a BC target"),
        (("--target", "mapf", "--n-trials", "0", "--study-name", "none"), "--n-trials 0 has no outputs to rewrite"),
    ):
        code, err = run_here(capsys, tmp_path, *args)
        assert code == 2 and match in err and len(err.strip().splitlines()) == 1, (args, err)
    assert not list(tmp_path.glob("*_trials.csv")) and not list(tmp_path.glob("*.journal"))  # nothing half-written
    # A study name taken by another target: refused, the study untouched.
    before = (bc_data / "grid.journal").read_bytes()
    code, err = run_here(capsys, bc_data, "--target", "mads", "--sampler", "grid", "--study-name", "grid", *BC_TOY)
    assert code == 2 and "exists with another target" in err, err
    assert (bc_data / "grid.journal").read_bytes() == before
    # The same target and sampler with other trial settings (here the validation seeds): the trials would not be
    # comparable, so the study refuses them too.
    toy = list(BC_TOY)
    toy[toy.index("--val-seeds") + 1] = "2"
    code, err = run_here(capsys, bc_data, "--target", "mapf", "--sampler", "grid", "--study-name", "grid", *toy)
    assert code == 2 and 'settings' in err and '"val_seeds": 1' in err, err  # names the study's own
    assert (bc_data / "grid.journal").read_bytes() == before
    with pytest.raises(TuneError, match="another target"):
        open_study("grid", "mapf", "tpe", storage_for(None, "grid", bc_data))
