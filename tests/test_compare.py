"""scripts/compare.py and reporting.pivot_table: several record files in one table; bad input exits 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sb3_flatland.errors import ResultsFileError
from sb3_flatland.evaluation import evaluate, read_records
from sb3_flatland.levels import get_level
from sb3_flatland.reporting import pivot_table, summarize

ROOT = Path(__file__).resolve().parent.parent
COMPARE = ROOT / "scripts" / "compare.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(COMPARE), *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    d = tmp_path_factory.mktemp("records")
    level = get_level(0)
    evaluate(["greedy"], [level], range(2), d / "a.csv", workers=1, progress=False)
    evaluate(["dla"], [level], range(2), d / "b.csv", workers=1, progress=False)
    return d / "a.csv", d / "b.csv"


def test_pivot_table_has_one_row_per_controller_and_exact_means():
    rows = [
        {"controller": "x", "level": "0", "success_rate": 1.0, "deadlock_rate": 0.0},
        {"controller": "x", "level": "0", "success_rate": 0.5, "deadlock_rate": 0.5},
        {"controller": "x", "level": "1", "success_rate": 0.25, "deadlock_rate": 0.0},
        {"controller": "y", "level": "1", "success_rate": 0.0, "deadlock_rate": 1.0},
    ]
    table = pivot_table(summarize(rows, metrics=("success_rate", "deadlock_rate")), "success_rate").splitlines()
    assert table[0] == "| controller | level 0 | level 1 |"
    assert table[2].startswith("| x | 0.75 [0.50, 1.00] | 0.25 [0.25, 0.25] |")
    assert table[3] == "| y | – | 0.00 [0.00, 0.00] |"


def test_compare_merges_files_orders_and_labels(records, tmp_path):
    a, b = records
    out = tmp_path / "cmp"
    res = run("--records", str(a), str(b), "--controllers", "dla", "greedy", "--label", "dla=Deadlock Avoidance", "--out", str(out))
    assert res.returncode == 0, res.stderr
    md = out.with_suffix(".md").read_text()
    success = {r["controller"]: r["success_rate_mean"] for r in summarize(read_records(a) + read_records(b))}
    section = md.split("## success")[1].split("##")[0]
    lines = [ln for ln in section.splitlines() if ln.startswith("| ") and "controller" not in ln]
    assert [ln.split(" | ")[0] for ln in lines] == ["| Deadlock Avoidance", "| greedy"]
    assert f"{success['dla']:.2f}" in lines[0] and f"{success['greedy']:.2f}" in lines[1]
    assert "Deadlock Avoidance = `dla`" in md and "git revision" in md
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert out.with_name("cmp_metrics.png").stat().st_size > 10_000  # the per-metric bars beside the headline


def test_wall_time_is_a_metric_on_request(records, tmp_path):
    a, _ = records
    out = tmp_path / "cost"
    res = run("--records", str(a), "--metrics", "success_rate", "wall_time_s", "--out", str(out))
    assert res.returncode == 0, res.stderr
    section = out.with_suffix(".md").read_text().split("## wall time per episode [s]")[1]
    mean = sum(float(r["wall_time_s"]) for r in read_records(a)) / 2
    assert f"| greedy | {mean:.1f} [" in section


@pytest.mark.parametrize("spec, family", [
    ("greedy", "heuristic"), ("conflict_aware", "heuristic"), ("dla", "heuristic"), ("conflict_aware+greedy", "heuristic"),
    ("pp", "planner"), ("pp_decisions", "planner"), ("guarded:pp_decisions+greedy", "planner"),
    ("maze", "imitation"), ("guarded:results/maze_mcts/dispatch.zip+results/maze_mcts/routing.zip", "imitation"),
    ("results/paper_recipe/dispatch.zip+results/paper_recipe/routing.zip", "imitation"), ("mcts(4,10,0.9):maze", "imitation"),
    ("guarded:sb3_flatland/models/maze_dispatch.zip+sb3_flatland/models/maze_routing.zip", "imitation"),
    ("greedy+results/routing_level1/best_model.zip", "RL"), ("results/monolithic_level1/best_model.zip", "RL"),
    ("pp_decisions+logs/x/routing.zip", "RL"), ("judge", "RL"), ("judge+pp_decisions", "RL"),
])
def test_method_family_of_a_spec(spec, family):
    from sb3_flatland.reporting import method_family

    assert method_family(spec) == family


def test_headline_figure_needs_a_family_for_every_line(tmp_path):
    from sb3_flatland.reporting import plot_headline

    summary = summarize([{"controller": c, "level": "0", "success_rate": v} for c, v in (("a", 1.0), ("b", 0.5))],
                        metrics=("success_rate",))
    path = plot_headline(summary, tmp_path / "h.png", {"a": "planner", "b": "RL"})
    assert path.stat().st_size > 5_000
    with pytest.raises(ValueError, match="no known family for 'b'"):
        plot_headline(summary, tmp_path / "h.png", {"a": "planner", "b": "oracle"})


def test_duplicate_episode_in_two_files_is_refused(records, tmp_path):
    a, _ = records
    copy = tmp_path / "copy.csv"
    copy.write_text(a.read_text())
    res = run("--records", str(a), str(copy), "--out", str(tmp_path / "x"))
    assert res.returncode == 2 and "is in both" in res.stderr


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--label", "greedy"], "must be SPEC=NAME"),
        (["--controllers", "pp"], "no records for 'pp'"),
        (["--label", "pp=PP"], "not shown: pp"),
        (["--family", "greedy=oracle"], "unknown family 'oracle'; known: heuristic, planner, imitation, RL"),
        (["--family", "pp=planner"], "--family names controllers that are not shown: pp"),
    ],
)
def test_bad_input_is_one_line_exit_2(records, tmp_path, extra, needle):
    res = run("--records", str(records[0]), *extra, "--out", str(tmp_path / "x"))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and needle in lines[0], res.stderr


def test_missing_records_file(tmp_path):
    res = run("--records", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "x"))
    assert res.returncode == 2 and "does not exist" in res.stderr


PLOT_TRAINING = ROOT / "scripts" / "plot_training.py"


def test_validation_curves_load_and_plot(tmp_path):
    import numpy as np

    from sb3_flatland.training.curves import load_curve

    run = tmp_path / "run"
    run.mkdir()
    np.savez(run / "evaluations.npz", timesteps=np.array([10, 20]), results=np.array([[0.0, 1.0], [2.0, 2.0]]),
             ep_lengths=np.array([[5, 5], [6, 6]]))
    steps, mean, std = load_curve(run)
    assert steps.tolist() == [10, 20] and mean.tolist() == [0.5, 2.0] and std.tolist() == [0.5, 0.0]
    bad = tmp_path / "bad"
    bad.mkdir()
    np.savez(bad / "evaluations.npz", other=np.zeros(2))
    with pytest.raises(ResultsFileError, match="not an evaluation log"):
        load_curve(bad)
    out = tmp_path / "curves.png"
    res = subprocess.run([sys.executable, str(PLOT_TRAINING), "--run", f"a={run}", "--out", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert out.stat().st_size > 10_000
    md = out.with_suffix(".md").read_text()
    assert "| a | 2 | 20 | 2.00 ± 0.00 | 20 | 2.00 ± 0.00 | +0.00 |" in md and "git revision" in md
    # The success curve: the best evaluation, the last, and how far below the best the last one ended.
    np.savez(run / "evaluations.npz", timesteps=np.array([10, 20, 30]), results=np.zeros((3, 2)),
             ep_lengths=np.ones((3, 2)), successes=np.array([[0.5, 0.7], [0.9, 0.7], [0.6, 0.6]]))
    assert load_curve(run, "success")[1].tolist() == pytest.approx([0.6, 0.8, 0.6])
    res = subprocess.run([sys.executable, str(PLOT_TRAINING), "--run", f"a={run}", "--metric", "success", "--out", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "| a | 3 | 20 | 0.80 ± 0.10 | 30 | 0.60 ± 0.00 | -0.20 |" in out.with_suffix(".md").read_text()
    old = tmp_path / "old"
    old.mkdir()
    np.savez(old / "evaluations.npz", timesteps=np.array([10]), results=np.zeros((1, 2)), ep_lengths=np.ones((1, 2)))
    with pytest.raises(ResultsFileError, match="has no success per episode"):
        load_curve(old, "success")


@pytest.mark.parametrize("args, needle", [
    (["--run", "nolabel"], "must be LABEL=RUN_DIR"),
    (["--run", "a=/no/such/run"], "does not exist"),
    (["--run", "a=.", "--out", "x.pdf"], "must end in .png"),
    (["--run", "a=.", "--metric", "reward"], "unknown --metric 'reward'; known: return, success"),
])
def test_plot_training_bad_input(args, needle):
    res = subprocess.run([sys.executable, str(PLOT_TRAINING), *args], capture_output=True, text=True, cwd=ROOT, timeout=120)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and needle in lines[0], res.stderr


def test_paired_differences_pair_by_seed_with_exact_mean_and_standard_error():
    from sb3_flatland.reporting import paired_differences, paired_table

    rows = [
        {"controller": "a", "level": "0", "seed": 0, "success_rate": 1.0},
        {"controller": "a", "level": "0", "seed": 1, "success_rate": 0.5},
        {"controller": "a", "level": "0", "seed": 2, "success_rate": 0.5},  # no partner: left out
        {"controller": "b", "level": "0", "seed": 1, "success_rate": 0.75},
        {"controller": "b", "level": "0", "seed": 0, "success_rate": 0.5},
        {"controller": "a", "level": "1", "seed": 0, "success_rate": 0.0},
        {"controller": "b", "level": "1", "seed": 0, "success_rate": 0.25},
    ]
    (d0, d1) = paired_differences(rows, "a", "b")
    # level 0: differences +0.5 and -0.25 -> mean 0.125, sd 0.53033, se 0.375
    assert (d0["level"], d0["n"]) == ("0", 2) and d0["mean"] == pytest.approx(0.125) and d0["se"] == pytest.approx(0.375)
    assert (d1["level"], d1["n"], d1["mean"]) == ("1", 1, -0.25) and d1["se"] != d1["se"]  # NaN for one pair
    table = paired_table(rows, [("a", "b")], labels={"a": "A"}).splitlines()
    assert table[0] == "| difference | level 0 | level 1 |"
    assert table[2] == "| A − b | +0.125 ± 0.375 (2) | -0.250 ± nan (1) |"  # the sign is shown


def test_compare_paired_section_and_unshown_controller_error(records, tmp_path):
    a, b = records
    out = tmp_path / "cmp"
    res = run("--records", str(a), str(b), "--paired", "dla", "greedy", "--out", str(out))
    assert res.returncode == 0, res.stderr
    md = out.with_suffix(".md").read_text()
    assert "## Paired differences: success" in md and "| dla − greedy |" in md
    assert md.index("## Paired differences") < md.index("- command:")
    res = run("--records", str(a), "--controllers", "greedy", "--paired", "greedy", "dla", "--out", str(out))
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0
    assert "--paired names controllers that are not shown: dla" in res.stderr


def test_rates_that_cancel_show_a_zero_difference_not_minus_zero():
    from sb3_flatland.reporting import paired_differences, paired_table

    # 6/7 - 1 and 4/7 - 3/7 cancel in exact arithmetic; their floats sum to -5.6e-17.
    rows = [{"controller": c, "level": "0", "seed": s, "success_rate": v}
            for c, s, v in [("a", 0, 6 / 7), ("b", 0, 1.0), ("a", 1, 4 / 7), ("b", 1, 3 / 7)]]
    (d,) = paired_differences(rows, "a", "b")
    assert d["mean"] != 0.0 and abs(d["mean"]) < 1e-12  # the noise is in the mean itself
    assert paired_table(rows, [("a", "b")]).splitlines()[2].startswith("| a − b | +0.000 ± ")
