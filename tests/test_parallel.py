"""The parallel backends (sb3_flatland.parallel): local processes and Ray give the same records and shards;
unknown backends, unreachable clusters and a stray --address are one clear error."""

from __future__ import annotations

import math
import os
import secrets
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from extras import extra

from sb3_flatland.evaluation import evaluate
from sb3_flatland.parallel import BACKENDS, BackendError, check_backend, run_tasks
from sb3_flatland.training.trajectories import collect, episode_tasks, read_shard

ROOT = Path(__file__).resolve().parent.parent
TASKS = dict(expert="greedy", record=("routing",), drivers=(("dispatch", "greedy"), ("routing", "expert")))


@pytest.fixture(scope="module")
def token(tmp_path_factory) -> Path:
    """A Ray authentication token of the tests' own: Ray's token authentication otherwise writes ~/.ray/auth_token."""
    path = tmp_path_factory.mktemp("ray") / "auth_token"
    path.write_text(secrets.token_hex(32))
    return path


@pytest.fixture(scope="module")
def ray_instance(token):
    ray = extra("ray")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_AUTH_TOKEN_PATH", str(token))
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            yield ray
        finally:
            ray.shutdown()


def _comparable(rows: list[dict]) -> list[dict]:
    """Rows sorted by episode, without their wall time, NaN as None (NaN != NaN)."""
    rows = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items() if k != "wall_time_s"}
            for r in rows]
    return sorted(rows, key=lambda r: (r["controller"], r["level"], r["seed"]))


def test_ray_and_local_evaluations_give_the_same_records(tmp_path, ray_instance):
    local = evaluate(["greedy"], [0], range(2), tmp_path / "local.csv", workers=2, progress=False, backend="local")
    remote = evaluate(["greedy"], [0], range(2), tmp_path / "ray.csv", workers=2, progress=False, backend="ray")
    assert len(local) == 2
    assert _comparable(remote) == _comparable(local)
    # Resumable as on local processes: a rerun finds every episode done.
    assert _comparable(evaluate(["greedy"], [0], range(2), tmp_path / "ray.csv", progress=False, backend="ray")) == _comparable(local)


def test_ray_and_local_collections_give_the_same_shards(tmp_path, ray_instance):
    tasks = episode_tasks([0], range(10000, 10002), **TASKS)
    summaries = {b: collect(tasks, tmp_path / b, workers=2, progress=False, backend=b) for b in BACKENDS}
    assert summaries["ray"]["decisions"] == summaries["local"]["decisions"] and summaries["ray"]["episodes"] == 2
    for task in tasks:
        (a, meta_a), (b, meta_b) = (read_shard(tmp_path / backend / task.shard_name) for backend in BACKENDS)
        assert sorted(a) == sorted(b) and a["routing__mask"].shape[0] > 0
        for key in a:
            assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]), key
        meta_a.pop("wall_time_s"), meta_b.pop("wall_time_s")
        assert meta_a == meta_b


def test_a_task_error_on_ray_is_the_tasks_own_exception(ray_instance):
    with pytest.raises(ValueError, match="invalid literal"):
        list(run_tasks(int, ["1", "x"], backend="ray"))


def test_unknown_backend_and_stray_address_are_backend_errors(tmp_path):
    with pytest.raises(BackendError, match="unknown backend 'dask'; known: local, ray"):
        run_tasks(abs, [1], backend="dask")
    with pytest.raises(BackendError, match="unknown backend"):
        evaluate(["greedy"], [0], range(1), tmp_path / "ev.csv", progress=False, backend="dask")
    with pytest.raises(BackendError, match="needs the ray backend"):
        check_backend("local", address="1.2.3.4:1")
    assert not (tmp_path / "ev.csv").exists()
    assert list(run_tasks(abs, [-1, -2], workers=1)) == [1, 2]  # local, in process, in order


def test_an_unreachable_cluster_is_one_backend_error(token):
    extra("ray")
    # In a fresh process: Ray is initialised in this one (and then reused), and Ray reads its connection timeouts
    # from the environment at start. They are shortened from minutes to seconds; the token makes Ray really try to
    # connect (without one it refuses at once).
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_gcs_server_port_wait_time_s": "1",
           "RAY_py_gcs_connect_timeout_s": "2", "RAY_gcs_rpc_server_connect_timeout_s": "1"}
    code = ("from sb3_flatland.parallel import BackendError, run_tasks\n"
            "try:\n    run_tasks(abs, [1], backend='ray', address='127.0.0.1:1')\n"
            "except BackendError as exc:\n    print('BackendError:', exc)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    lines = [line for line in res.stdout.splitlines() if line.startswith("BackendError:")]
    assert res.returncode == 0 and len(lines) == 1, res.stdout + res.stderr
    assert lines[0].startswith("BackendError: cannot reach the Ray cluster at '127.0.0.1:1': ")


@pytest.mark.parametrize("script", ["evaluate.py", "train_bc.py"])
def test_address_without_the_ray_backend_is_one_line_and_exit_2(script, tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--address", "1.2.3.4:1"],
                         capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip() == f"{script}: error: --address needs --backend ray"
