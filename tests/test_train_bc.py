"""scripts/train_bc.py: the imitation loop end to end at toy size, resume, and its one-line errors."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "train_bc.py"

TOY = {
    "learn": ["routing"], "drivers": {"dispatch": "expert"}, "mapf_layout": "look_through", "levels": [0],
    "episodes_per_level": 2, "iterations": 2, "beta": [1.0, 0.5],
    "networks": {"routing": {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": [8]}}},
    "bc": {"epochs": 2, "batch_size": 64}, "validation": {"levels": [0], "seeds": 1},
}


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args, "--workers", "1", "--no-progress"], capture_output=True,
                          text=True, cwd=ROOT, timeout=600)


def run_here(capsys, *args: str) -> tuple[int, str]:
    """The command in this process: (exit code, stderr); for the refusals, which exit before any work."""
    from sb3_flatland.commands.train_bc import main

    try:
        code = main([*args, "--workers", "1", "--no-progress"])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.fixture()
def toy_conf(tmp_path) -> Path:
    dispatch = {**TOY, "learn": ["dispatch"], "drivers": {"routing": "greedy"}, "iterations": 1,
                "networks": {"dispatch": {"policy": "MultiInputPolicy", "policy_kwargs": {
                    "features_extractor": "mads", "features_extractor_kwargs": {"embed_dim": 8, "net_arch": [8]}, "net_arch": [8]}}}}
    path = tmp_path / "bc.yml"
    path.write_text(yaml.safe_dump({"routing": TOY, "dispatch": dispatch}))
    return path


def curve(run_dir: Path) -> list[dict]:
    with (run_dir / "curve.csv").open() as f:
        return list(csv.DictReader(f))


def test_the_loop_runs_end_to_end_and_resumes_per_iteration(tmp_path, toy_conf):
    from sb3_contrib import MaskablePPO

    from sb3_flatland.controllers.policy import PolicyController
    from sb3_flatland.training.trajectories import load_dataset

    res = run("--view", "routing", "--conf", str(toy_conf), "--log-root", str(tmp_path / "logs"), "--iterations", "1")
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "logs" / "bc" / "routing_1"
    assert [r["iteration"] for r in curve(run_dir)] == ["0"]
    shard = run_dir / "iter_0" / "data" / "L0_s10000.npz"
    mtime = shard.stat().st_mtime_ns
    # Resume to the config's two iterations: iteration 0 is kept as it is, iteration 1 is driven by its clone.
    res = run("--resume", str(run_dir), "--iterations", "2", "--export", str(tmp_path / "shipped"))
    assert res.returncode == 0, res.stderr[-2000:]
    rows = curve(run_dir)
    assert [r["iteration"] for r in rows] == ["0", "1"] and shard.stat().st_mtime_ns == mtime
    assert float(rows[0]["beta"]) == 1.0 and float(rows[1]["beta"]) == 0.5
    from sb3_flatland.reporting import git_revision

    assert rows[1]["git_rev"] == git_revision() and f"`{git_revision()}`" in (run_dir / "curve.md").read_text()
    assert int(rows[1]["decisions_total"]) == int(rows[0]["decisions_total"]) + int(rows[1]["decisions_new"])
    for name in ("config.yml", "command.txt", "curve.md", "curve.png", "routing.zip", "best_iteration.txt",
                 "iter_1/routing.zip", "iter_1/bc_routing.csv", "iter_1/validation.csv"):
        assert (run_dir / name).exists(), name
    assert len((run_dir / "command.txt").read_text().splitlines()) == 2
    second = load_dataset([run_dir / "iter_1" / "data"], "routing")
    assert {Path(p).name for p in second.shards} == {"L0_s11000.npz", "L0_s11001.npz"}
    from sb3_flatland.training.trajectories import read_shard

    meta = read_shard(second.shards[0])[1]
    assert meta["beta"] == 0.5 and meta["drivers"]["routing"].endswith("iter_0/routing.zip")
    # The shipped model: MaskablePPO loads it; it keeps its decision set and MAPF layout.
    model = MaskablePPO.load(tmp_path / "shipped" / "routing.zip")
    assert PolicyController(model).mapf_layout == "look_through"
    assert (tmp_path / "shipped" / "routing_curve.md").exists() and (tmp_path / "shipped" / "routing_command.txt").exists()


def test_a_dispatch_stage_with_a_partner_router(tmp_path, toy_conf):
    res = run("--view", "dispatch", "--conf", str(toy_conf), "--log-root", str(tmp_path))
    assert res.returncode == 0, res.stderr[-2000:]
    rows = curve(tmp_path / "bc" / "dispatch_1")
    assert len(rows) == 1 and int(rows[0]["decisions_new"]) > 0
    assert "+greedy" in (tmp_path / "bc" / "dispatch_1" / "iter_0" / "validation.csv").read_text()


def test_bad_input_is_one_line_and_exit_2(tmp_path, toy_conf, capsys):
    bad = yaml.safe_load(toy_conf.read_text())
    bad["routing"]["beta"] = [2.0]
    bad["routing"]["typo_key"] = 1
    bad_conf = tmp_path / "bad.yml"
    bad_conf.write_text(yaml.safe_dump(bad))
    truncated = tmp_path / "t.zip"
    truncated.write_bytes(b"PK\x03\x04 not really")
    cases = [
        (("--view", "nope"), "unknown view"),
        (("--view", "routing", "--conf", str(tmp_path / "missing.yml")), "does not exist"),
        (("--view", "routing", "--conf", str(bad_conf)), "unknown key(s) 'typo_key'"),
        (("--view", "routing", "--conf", str(toy_conf), "--expert", "oracle"), "unknown expert"),
        (("--view", "routing", "--conf", str(toy_conf), "--driver", "dispatch=nowhere.zip"), "nowhere.zip"),
        (("--view", "routing", "--conf", str(toy_conf), "--init", f"routing={truncated}"), "not a Stable-Baselines3 model"),
        (("--view", "routing", "--conf", str(toy_conf), "--driver", "routing=greedy"), "learned"),
        (("--resume", str(tmp_path)), "not a run folder"),
    ]
    for args, needle in cases:
        code, err = run_here(capsys, *args, "--log-root", str(tmp_path / "logs"))
        assert code == 2, (args, err[-1000:])
        assert len(err.strip().splitlines()) == 1 and needle in err, (args, err)
    assert not (tmp_path / "logs").exists()  # nothing half-made


def test_a_corrupt_shard_in_a_run_is_refused_on_resume(tmp_path, toy_conf):
    res = run("--view", "routing", "--conf", str(toy_conf), "--log-root", str(tmp_path), "--iterations", "1")
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "bc" / "routing_1"
    shard = run_dir / "iter_0" / "data" / "L0_s10000.npz"
    shard.write_bytes(shard.read_bytes()[:100])
    res = run("--resume", str(run_dir), "--iterations", "2")
    assert res.returncode == 2 and "corrupt or truncated" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_a_run_from_trained_models_validates_them_first(tmp_path, toy_conf):
    res = run("--view", "routing", "--conf", str(toy_conf), "--log-root", str(tmp_path), "--iterations", "1")
    assert res.returncode == 0, res.stderr[-2000:]
    start = tmp_path / "bc" / "routing_1" / "routing.zip"
    res = run("--view", "routing", "--conf", str(toy_conf), "--log-root", str(tmp_path), "--iterations", "1",
              "--init", f"routing={start}")
    assert res.returncode == 0, res.stderr[-2000:]
    run_dir = tmp_path / "bc" / "routing_2"
    rows = curve(run_dir)
    assert [r["iteration"] for r in rows] == ["-1", "0"]  # the starting models, then one iteration
    assert (run_dir / "init_validation.csv").exists() and "| start |" in (run_dir / "curve.md").read_text()
    best = int((run_dir / "best_iteration.txt").read_text().split()[0])
    chosen = start if best < 0 else run_dir / "iter_0" / "routing.zip"
    assert (run_dir / "routing.zip").read_bytes() == chosen.read_bytes()
    # --export-trained ships what the run trained, whatever the starting models validated.
    res = run("--resume", str(run_dir), "--export", str(tmp_path / "trained"), "--export-trained")
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "trained" / "routing.zip").read_bytes() == (run_dir / "iter_0" / "routing.zip").read_bytes()
    assert (tmp_path / "trained" / "routing_exported_iteration.txt").read_text().startswith("0\n")
    res = run("--resume", str(run_dir), "--export-trained")
    assert res.returncode == 2 and "needs --export" in res.stderr


def test_dagger_agreement_counts_the_students_own_answers(tmp_path):
    import numpy as np

    from sb3_flatland.levels import get_level
    from sb3_flatland.training.trajectories import EpisodeTask, collect_episode, write_shard

    drivers = (("dispatch", "expert"), ("routing", "random"))
    arrays, meta = collect_episode(EpisodeTask(level=get_level(0), seed=3, expert="greedy", drivers=drivers, beta=0.0))
    write_shard(tmp_path / "student" / "a.npz", arrays, meta)
    script = ROOT / "scripts" / "dagger_agreement.py"
    res = subprocess.run([sys.executable, str(script), "--data", str(tmp_path / "student")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    choice = arrays["routing__mask"].sum(axis=1) > 1
    agree = (arrays["routing__action"][choice] == arrays["routing__expert_action"][choice]).mean()
    assert f"| all | {int(choice.sum())} | {agree:.3f} | 0.000 |" in res.stdout  # greedy always answers Planned
    mixed, meta = collect_episode(EpisodeTask(level=get_level(0), seed=3, expert="greedy", drivers=drivers, beta=0.5))
    write_shard(tmp_path / "mixed" / "a.npz", mixed, meta)
    res = subprocess.run([sys.executable, str(script), "--data", str(tmp_path / "mixed")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and "only beta = 0" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert np.isfinite(agree)
