"""scripts/ablation.py at toy size: six combinations of tiny learned and heuristic layers, resume, bad models exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sb3_flatland.evaluation import read_records

ROOT = Path(__file__).resolve().parent.parent
ABLATION = ROOT / "scripts" / "ablation.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ABLATION), *args], capture_output=True, text=True, cwd=ROOT, timeout=600)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> tuple[Path, Path]:
    """(dispatch, routing): untrained tiny networks of the two views, saved as behavioural cloning saves them."""
    from sb3_flatland.training.bc import new_model, save_model

    d = tmp_path_factory.mktemp("models")
    mads = {"features_extractor": "mads", "features_extractor_kwargs": {"embed_dim": 8, "net_arch": [8]}, "net_arch": [8]}
    return (save_model(new_model("dispatch", "MultiInputPolicy", mads), d / "dispatch.zip"),
            save_model(new_model("routing", "MlpPolicy", {"net_arch": [8]}), d / "routing.zip"))


def test_six_combinations_report_and_resume(models, tmp_path):
    dispatch, routing = models
    out = tmp_path / "ablation"
    args = ("--dispatch", str(dispatch), "--routing", str(routing), "--levels", "0", "--seeds", "1", "--workers", "1",
            "--out", str(out), "--no-progress")
    res = run(*args)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = read_records(out.with_suffix(".csv"))
    specs = [f"{d}+{r}" for d in (dispatch, "conflict_aware", "greedy") for r in (routing, "greedy")]
    assert sorted(r["controller"] for r in rows) == sorted(specs)
    assert {(r["level"], r["seed"]) for r in rows} == {("0", 0)}
    md = out.with_suffix(".md").read_text()
    labels = ["learned MADS + learned MAPF", "learned MADS + greedy", "conflict-aware + learned MAPF",
              "conflict-aware + greedy", "greedy + learned MAPF", "greedy + greedy"]
    for title in ("## success", "## deadlock", "## cancelled", "## delay"):
        table = md.split(title, 1)[1].split("##", 1)[0]
        # One row per combination, in the ablation's order, with the (single-episode) value of each.
        assert [ln.split(" | ")[0][2:] for ln in table.splitlines() if ln.startswith("| ") and "controller" not in ln] == labels
    assert "learned MADS + learned MAPF = `" + specs[0] + "`" in md
    assert "command: `python scripts/ablation.py" in md and "git revision" in md
    assert out.with_suffix(".png").stat().st_size > 10_000
    # Resume: every episode is in the CSV already, so nothing is run or appended again.
    before = out.with_suffix(".csv").read_text()
    res = run(*args)
    assert res.returncode == 0, res.stderr[-2000:]
    assert out.with_suffix(".csv").read_text() == before


@pytest.mark.parametrize("which, needle", [
    ("missing", "--dispatch model '{path}' does not exist"),
    ("routing", "is a model of the routing view, not of the dispatch view"),
])
def test_a_missing_or_wrong_model_is_one_line_exit_2(which, needle, models, tmp_path):
    dispatch, routing = models
    path = tmp_path / "missing.zip" if which == "missing" else routing
    res = run("--dispatch", str(path), "--routing", str(routing), "--levels", "0", "--seeds", "1", "--out", str(tmp_path / "x"))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and needle.format(path=path) in lines[0], res.stderr
    assert not (tmp_path / "x.csv").exists()
