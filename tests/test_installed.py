"""The package works installed outside the checkout: a non-editable install (no deps, no build isolation) into a
temporary folder, imported from there in a fresh interpreter whose working directory is outside the checkout,
finds its shipped models and plays ``maze`` (shielded) on level 0, seed 0 exactly as the committed record says."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_flatland.evaluation import read_records
from sb3_flatland.sim.metrics import EpisodeMetrics
from test_results import _same

ROOT = Path(__file__).resolve().parent.parent
#: The committed record of the shipped agent on the test seeds.
RECORDS = ROOT / "results" / "maze_plan_reading.csv"
#: What the install needs from the checkout (setup.cfg reads README.md as the long description).
SOURCES = ("pyproject.toml", "setup.cfg", "README.md", "sb3_flatland")

PROBE = """
import json, sys
from pathlib import Path
import sb3_flatland
from sb3_flatland.evaluation import evaluate_episode
from sb3_flatland.models import SHIPPED_MODELS, model_path
from sb3_flatland.sim.options import SimOptions
site = Path(sys.argv[1]).resolve()
assert Path(sb3_flatland.__file__).resolve().is_relative_to(site), sb3_flatland.__file__
models = {name: str(model_path(name)) for name in SHIPPED_MODELS}
print(json.dumps({"package": sb3_flatland.__file__, "models": models,
                  "metrics": evaluate_episode("maze", 0, 0, SimOptions(shield=True)).metrics.as_dict()}))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A copy of the sources built and installed into a temporary folder (the checkout's build/ untouched)."""
    src, site = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("site")
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copyfile(ROOT / name, src / name)
    res = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                          "--no-index", "--disable-pip-version-check", "--target", str(site), str(src)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    return site


def test_the_installed_package_plays_maze_as_its_record(installed, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(installed)}  # the checkout is on no path of the interpreter
    res = subprocess.run([sys.executable, "-c", PROBE, str(installed)], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert Path(out["package"]).resolve().is_relative_to(installed.resolve())
    for name, path in out["models"].items():
        assert Path(path).resolve().is_relative_to(installed.resolve()) and Path(path).is_file(), name

    (row,) = [r for r in read_records(RECORDS) if r["controller"] == "maze@shield" and r["level"] == "0" and r["seed"] == 0]
    # Every metric the record holds: ``n_shield_holds`` postdates it (empty, read as NaN, in its rows).
    predates = {k for k in EpisodeMetrics.field_names() if row[k] != row[k]}
    assert predates <= {"n_shield_holds"}, predates
    for k in set(EpisodeMetrics.field_names()) - predates:
        assert _same(float(row[k]), float(out["metrics"][k])), (k, row[k], out["metrics"][k])
