"""The RLlib example (scripts/train_rllib.py): its multi-agent env over the trains' parallel env, and a short run.

Skipped where RLlib is not installed (``make test``); ``make rllib`` installs it and requires it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from extras import extra

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def env_class():
    extra("ray.rllib")
    from sb3_flatland.commands import train_rllib

    return train_rllib.make_env_class()


def test_each_train_is_a_dispatch_then_a_routing_agent_and_only_deciders_are_asked(env_class):
    from sb3_flatland.registry import make_controller
    from sb3_flatland.evaluation import evaluate_episode

    env = env_class({"level": 0, "seeds": [3]})
    obs, _ = env.reset()
    greedy = make_controller("greedy")
    greedy.reset(env.env.sim)
    seen, done_once = [], []
    over = False
    while not over:
        pending = env.env.sim.pending
        asked = {a for a in obs if a in env._live}
        assert asked == {f"{'dispatch' if d.kind == 0 else 'routing'}_{d.handle}" for d in pending}
        for a in asked:
            assert env.observation_spaces[a].contains(obs[a]), a
        seen += sorted(asked)
        answers = greedy.act(env.env.sim, pending)
        obs, rewards, term, trunc, _ = env.step({a: answers[int(a.split("_")[1])] for a in asked})
        done_once += [a for a in term if a != "__all__" and (term[a] or trunc.get(a))]
        over = term["__all__"]
    assert len(done_once) == len(set(done_once))  # every agent ends once
    # Every train dispatched ends its dispatch agent (terminated at departure) and its routing agent.
    assert set(done_once) == set(seen)
    assert env.metrics == evaluate_episode("greedy", 0, 3).metrics.as_dict()


def test_a_short_run_writes_its_curve_and_resumes(tmp_path):
    extra("ray.rllib")
    cmd = [sys.executable, str(ROOT / "scripts" / "train_rllib.py"), "--iterations", "1", "--batch", "300",
           "--val-seeds", "1", "--out", str(tmp_path / "run")]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    lines = (tmp_path / "run" / "curve.csv").read_text().splitlines()
    assert lines[0] == "iteration,decisions,validation_success,wall_s" and [l.split(",")[0] for l in lines[1:]] == ["0", "1"]
    assert (tmp_path / "run" / "checkpoint").is_dir() and (tmp_path / "run" / "curve.png").is_file()
    res = subprocess.run(cmd[:3] + ["2"] + cmd[4:] + ["--resume"], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert [l.split(",")[0] for l in (tmp_path / "run" / "curve.csv").read_text().splitlines()[1:]] == ["0", "1", "2"]


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "train_rllib.py"), "--out", str(tmp_path / "none"),
                          "--resume"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and ("no checkpoint in" in lines[0] or "RLlib is not installed" in lines[0]), res.stderr
