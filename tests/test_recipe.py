"""The paper's search-and-clone recipe (sb3_flatland.training.recipe, train_bc.py --recipe) at toy size."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from sb3_flatland.levels import Level
from sb3_flatland.training.dagger import DaggerConfig, DaggerConfigError, level_from_config
from sb3_flatland.training.recipe import recipe_stages, resolve_stage_refs

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "train_bc.py"
TINY = {"n_trains": 2, "width": 25, "height": 25, "n_cities": 2, "malfunction_interval": 0}
MAPF_NET = {"routing": {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": [8], "activation_fn": "relu"}}}
MADS_NET = {"dispatch": {"policy": "MultiInputPolicy", "policy_kwargs": {
    "features_extractor": "mads", "features_extractor_kwargs": {"embed_dim": 8, "net_arch": [8], "activation": "tanh"},
    "net_arch": [8]}}}
COMMON = {"episodes_per_level": 1, "beta": [1.0], "bc": {"epochs": 2, "batch_size": 64},
          "validation": {"levels": [TINY], "seeds": 1}, "levels": [TINY]}
# MAPF by MCTS over a tiny curriculum (the second stage stops once validation success exceeds 0), then MADS by BC
# on conflict-aware dispatching, then MCTS/BC refinement of MADS with the frozen MAPF.
TOY = {
    "recipes": {"toy": ["mapf_a", "mapf_b", "mads_bc", "mads_mcts"]},
    "mapf_a": {**COMMON, "learn": ["routing"], "drivers": {"dispatch": "conflict_aware"}, "expert": "mcts(2,4):student",
               "iterations": 1, "networks": MAPF_NET},
    "mapf_b": {**COMMON, "learn": ["routing"], "init": {"routing": "@mapf_a"}, "drivers": {"dispatch": "conflict_aware"},
               "expert": "mcts(2,4):student", "iterations": 3, "until": 0.0},
    "mads_bc": {**COMMON, "learn": ["dispatch"], "drivers": {"routing": "@mapf_b"}, "expert": "conflict_aware",
                "iterations": 1, "networks": MADS_NET},
    "mads_mcts": {**COMMON, "learn": ["dispatch"], "init": {"dispatch": "@mads_bc"}, "drivers": {"routing": "@mapf_b"},
                  "expert": "mcts(2,4,0.99):student", "iterations": 1},
}


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args, "--workers", "1", "--no-progress"], capture_output=True,
                          text=True, cwd=ROOT, timeout=900)


def test_the_paper_loop_runs_end_to_end_at_toy_size_and_resumes(tmp_path):
    from sb3_flatland.training.trajectories import read_shard

    conf = tmp_path / "bc.yml"
    conf.write_text(yaml.safe_dump(TOY))
    res = run("--recipe", "toy", "--conf", str(conf), "--log-root", str(tmp_path / "logs"), "--export", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr[-3000:]
    run_dir = tmp_path / "logs" / "bc" / "toy_1"
    with (run_dir / "curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    stages = [r["stage"] for r in rows]
    # mapf_b starts from mapf_a's model (validated first: row -1) and stops at its first iteration above 0.0 success.
    assert stages[0] == "mapf_a" and stages[-1] == "mads_mcts" and "mads_bc" in stages
    b = [r for r in rows if r["stage"] == "mapf_b"]
    assert b[0]["iteration"] == "-1"
    its = [float(r["val_success"]) for r in b[1:]]
    assert all(v <= 0.0 for v in its[:-1]) and (its[-1] > 0.0 or len(its) == 3)
    # The first stage's search had no student yet: uniform priors, greedy routing roll-outs; the next one searches
    # over the previous stage's model.
    meta_a = read_shard(next((run_dir / "mapf_a" / "iter_0" / "data").glob("*.npz")))[1]
    assert meta_a["expert"] == "mcts(2,4):conflict_aware+greedy"
    meta_b = read_shard(next((run_dir / "mapf_b" / "iter_0" / "data").glob("*.npz")))[1]
    assert meta_b["expert"] == f"mcts(2,4):conflict_aware+{run_dir / 'mapf_a' / 'routing.zip'}"
    meta_m = read_shard(next((run_dir / "mads_mcts" / "iter_0" / "data").glob("*.npz")))[1]
    assert meta_m["expert"] == f"mcts(2,4,0.99):{run_dir / 'mads_bc' / 'dispatch.zip'}+{run_dir / 'mapf_b' / 'routing.zip'}"
    assert meta_m["drivers"]["routing"] == str(run_dir / "mapf_b" / "routing.zip")
    assert (tmp_path / "out" / "routing.zip").read_bytes() == (run_dir / "mapf_b" / "routing.zip").read_bytes()
    assert (tmp_path / "out" / "dispatch.zip").read_bytes() == (run_dir / "mads_mcts" / "dispatch.zip").read_bytes()
    for name in ("toy_curve.md", "toy_curve.png", "toy_command.txt", "mapf_a_curve.md", "mads_mcts_curve.md"):
        assert (tmp_path / "out" / name).exists(), name
    # Resume after the last stage was lost mid-way (its iteration's clone and curve row gone): the finished stages
    # are kept as they are, the lost work is redone from the shards already collected.
    shard = next((run_dir / "mapf_a" / "iter_0" / "data").glob("*.npz"))
    last = next((run_dir / "mads_mcts" / "iter_0" / "data").glob("*.npz"))
    mtimes = shard.stat().st_mtime_ns, last.stat().st_mtime_ns
    (run_dir / "mads_mcts" / "curve.csv").unlink()
    (run_dir / "mads_mcts" / "iter_0" / "dispatch.zip").unlink()
    res = run("--resume", str(run_dir))
    assert res.returncode == 0, res.stderr[-3000:]
    with (run_dir / "curve.csv").open() as f:
        assert [r["stage"] for r in csv.DictReader(f)] == stages
    assert (shard.stat().st_mtime_ns, last.stat().st_mtime_ns) == mtimes
    assert (run_dir / "mads_mcts" / "iter_0" / "dispatch.zip").exists()


def test_recipe_errors_are_one_line_and_exit_2(tmp_path):
    conf = tmp_path / "bc.yml"
    bad_ref = {**TOY, "recipes": {"toy": ["mads_bc", "mapf_a"]}}
    conf.write_text(yaml.safe_dump(bad_ref))
    for args, match in (
        (("--recipe", "toy"), "names no earlier stage"),
        (("--recipe", "nope"), "unknown recipe 'nope'"),
        (("--recipe", "toy", "--iterations", "2"), "cannot be used with a recipe"),
    ):
        res = run(*args, "--conf", str(conf), "--log-root", str(tmp_path / "logs"))
        assert res.returncode == 2, (args, res.stderr)
        assert match in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "logs").exists()  # nothing half-written


def test_stage_references_and_level_mappings():
    data = yaml.safe_load(yaml.safe_dump(TOY))
    stages = recipe_stages(data, "toy")
    assert [s for s, _ in stages] == ["mapf_a", "mapf_b", "mads_bc", "mads_mcts"]
    resolved = resolve_stage_refs(dict(stages[3][1]), Path("/r"))
    assert resolved["init"] == {"dispatch": "/r/mads_bc/dispatch.zip"} and resolved["drivers"] == {"routing": "/r/mapf_b/routing.zip"}
    lv = level_from_config(TINY)
    assert isinstance(lv, Level) and (lv.n_trains, lv.width, lv.n_cities, lv.name) == (2, 25, 2, "2t_25x25_2c")
    with pytest.raises(DaggerConfigError, match="n_trains"):
        DaggerConfig.from_section({**TOY["mapf_a"], "levels": [{**TINY, "n_trains": 0}]}, "x")
    with pytest.raises(DaggerConfigError, match="until"):
        DaggerConfig.from_section({**TOY["mapf_a"], "until": 1.5}, "x")
    with pytest.raises(DaggerConfigError, match="driver of its own"):
        DaggerConfig.from_section({**TOY["mapf_a"], "drivers": {"dispatch": "expert"}}, "x")
    cfg = DaggerConfig.from_section({**TOY["mapf_a"], "dispatch_guard": True}, "x")
    assert cfg.expert_at({}) == "mcts(2,4):guarded:conflict_aware+greedy"
    assert cfg.expert_at({"routing": "m.zip"}) == "mcts(2,4):guarded:conflict_aware+m.zip"


def test_a_section_takes_the_shield_as_one_of_its_simulator_options():
    from sb3_flatland.sim.options import SimOptions
    from sb3_flatland.training.dagger import DaggerConfig, DaggerConfigError

    base = {"learn": ["routing"], "drivers": {"dispatch": "expert"}, "levels": [0], "validation": {"levels": [0], "seeds": 1}}
    assert DaggerConfig.from_section(base, "r").options == SimOptions()
    cfg = DaggerConfig.from_section({**base, "decision_set": "decision_points", "shield": True}, "r")
    assert cfg.options == SimOptions("decision_points", shield=True)
    with pytest.raises(DaggerConfigError, match=r"\[r\]: shield='yes' must be True or False"):
        DaggerConfig.from_section({**base, "shield": "yes"}, "r")
    with pytest.raises(DaggerConfigError, match=r"\[r\]: unknown decision set 'junctions'"):
        DaggerConfig.from_section({**base, "decision_set": "junctions"}, "r")
