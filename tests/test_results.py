"""The committed results reproduce from the committed code and checkpoints: every controller of every records file
under results/ (subfolders included) re-played at least once (its cheapest row), plus a seeded random sample of the
top-level records files' rows, at least ``SAMPLE`` per controller family, each compared on every metric field.

Every CSV table under results/ is either a records file re-played here, a records file re-played elsewhere or not at
all (named below with the reason), or not a records file (named below with what it is); every controller of a
re-played file is re-played, or named below with the reason it cannot be."""

from __future__ import annotations

import csv
import fnmatch
import math
import random
import subprocess
from pathlib import Path

import pytest

from sb3_flatland.evaluation import _evaluate_task, read_records, split_controller_name
from sb3_flatland.parallel import init_worker, run_tasks
from sb3_flatland.reporting import method_family
from sb3_flatland.sim.metrics import EpisodeMetrics
from sb3_flatland.sim.options import SimOptions

RESULTS = Path(__file__).resolve().parent.parent / "results"
#: Every metric field of a record (wall_time_s and git_rev are not metrics). The records write floats as Python's
#: repr (the csv module's str), so the parsed value is the written one exactly: comparing it exactly is comparing at
#: the precision written.
FIELDS = tuple(EpisodeMetrics.field_names())

#: The records were made on machines whose numpy had no AVX-512 kernels, and Flatland's timetable generator is not
#: independent of them: it takes ``np.mean`` of the trains' travel times and rounds, and at level 4 seed 992 numpy's
#: AVX-512 sum lands on the other side of an integer (max_episode_steps 125 instead of 134, then other departures).
#: The workers re-play with numpy's AVX-512 dispatch off (a no-op on a CPU without it), as the records were made.
RECORDS_CPU = "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL"

#: Rows sampled per (top-level records file, controller family).
SAMPLE = 5
#: The sample is drawn among a family's cheapest rows by recorded wall time (at least this many of them, or all those
#: under CHEAP_S), so that it fits CI's time; the levels still vary (level-4 heuristic episodes take a fraction of a
#: second).
POOL, CHEAP_S = 20, 1.0

#: CSV tables under results/ that are not per-episode records (glob patterns relative to results/: what they are).
NOT_RECORDS = {
    "joint_probe.csv": "one row per probe arm",
    "speed_impact.csv": "timetable curves",
    "*curve.csv": "training curves: DAgger / BC iterations, the judge's rounds, RLlib iterations",
    "*/bc_routing.csv": "behavioural cloning's epochs",
    "optuna/*_trials.csv": "Optuna's trials",
    "judge_tuning/*/episodes.csv": "the judge's tuning grid: episodes per threshold and margin, no controller column",
    "information_probe_heldout.csv": "the information probe's held-out accuracy per variant and layer",
    "information_probe_rescheduler_heldout.csv": "the information probe's held-out accuracy per variant and layer",
    "maze_speeds_heldout.csv": "the information probe's held-out accuracy per variant and layer",
    "plan_admissibility.csv": "scripts/plan_admissibility.py: a planner's masked moves per episode, no metric columns",
    "told_scale.csv": "scripts/plan_admissibility.py: a planner's masked moves per episode, no metric columns",
    "rescheduler_scale.csv": "scripts/plan_admissibility.py: a planner's masked moves per episode, no metric columns",
}
#: Records files that this module does not re-play (glob patterns relative to results/: why).
NOT_REPLAYED_FILES = {
    "behaviour_check/*.csv": "tests/test_behaviour_check.py re-plays a sample of its episodes",
    "information_probe_rescheduler_test.csv": "only students of the information probe (probe:*), built from their models "
                                              "in logs/information_probe_rescheduler/ (not committed), not by the "
                                              "registry",
    "maze_speeds_test.csv": "only the probe's student (probe:*) built from its models in logs/maze_speeds/ (not "
                            "committed), not by the registry: the same models as sb3_flatland/models/maze_*.student, "
                            "whose records (maze_plan_reading.csv, fractional_maze.csv) are re-played and equal these "
                            "(tests/test_plan_reading.py)",
    "mcts_gate_before/records.csv": "MCTS before 6c80120 (a search that saw no difference took Dispatch), kept to show "
                                    "the change: the code no longer plays these episodes (its README.md)",
}
#: Controllers of re-played records files whose rows cannot be re-played: ``{(file, controller): why}``.
TRAINED_ELSEWHERE = "the run's model stayed where it was trained (outside the repository); the folder keeps no copy"
FIRST_SESSION = ("the first training session's model (rev 0394413); the folder's best_model.zip is the resumed "
                 "session's (its rows, rev 9277eac, re-play from it)")
NOT_REPLAYED = {  # a controller may be a glob pattern
    ("information_probe.csv", "probe:*"): "a student of the information probe: built by "
                                          "sb3_flatland.commands.information_probe from its model in "
                                          "logs/information_probe/ (not committed), not by the registry",
    ("information_probe_rescheduler.csv", "probe:*"): "a student of the information probe: built by "
                                          "sb3_flatland.commands.information_probe from its model in "
                                          "logs/information_probe_rescheduler/ (not committed), not by the registry",
    ("maze_speeds.csv", "probe:*"): "the shipped maze's student in the probe: built by "
                                    "sb3_flatland.commands.information_probe from its model in logs/maze_speeds/ (not "
                                    "committed; the package holds the same files), not by the registry",
    ("monolithic_level1/evaluation.csv", "/tmp/run3/logs/maskable_ppo/monolithic_1/best_model.zip"): FIRST_SESSION,
    ("tree_lstm_level1/evaluation.csv", "/tmp/run3/logs/maskable_ppo/monolithic_2/best_model.zip"): FIRST_SESSION,
    ("no_collapse/dispatch/evaluation.csv", "/tmp/exp/nc/maskable_ppo/dispatch_1/best_model.zip+greedy"): TRAINED_ELSEWHERE,
    ("no_collapse/monolithic/evaluation.csv", "/tmp/exp/nc_mono_lin/maskable_ppo/monolithic_1/best_model.zip"): TRAINED_ELSEWHERE,
    ("no_collapse/monolithic_train/evaluation.csv", "/tmp/runs_mono/maskable_ppo/monolithic_1/best_model.zip"): TRAINED_ELSEWHERE,
    ("no_collapse/routing/evaluation.csv", "greedy+/tmp/exp/nc/maskable_ppo/routing_1/best_model.zip"): TRAINED_ELSEWHERE,
    ("no_collapse/routing/evaluation.csv", "greedy+/tmp/exp/nc/maskable_ppo/routing_1/warm_start/routing.zip"): TRAINED_ELSEWHERE,
    ("no_collapse/routing_make_run/evaluation.csv",
     "greedy+/tmp/runs_route3x/maskable_ppo/routing_1/best_model.zip@shield"): TRAINED_ELSEWHERE,
    ("no_collapse/routing_make_run/evaluation.csv",
     "greedy+/tmp/runs_route3x/maskable_ppo/routing_1/warm_start/routing.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/dagger/evaluation.csv",
     "greedy+/work/runs/l3_dagger_train/maskable_ppo/routing_1/best_model.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/dagger/evaluation.csv",
     "greedy+/work/runs/l3_dagger_train/maskable_ppo/routing_1/warm_start/routing.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/dagger_share25/evaluation.csv",
     "greedy+/work/runs/l3_share25/maskable_ppo/routing_1/best_model.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/dagger_share25/evaluation.csv",
     "greedy+/work/runs/l3_dagger_train/maskable_ppo/routing_1/warm_start/routing.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/dispatch_global/evaluation.csv",
     "/work/runs/d3_global/maskable_ppo/dispatch_1/warm_start/dispatch.zip+greedy@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/dispatch_train/evaluation.csv",
     "/work/runs/d3_train/maskable_ppo/dispatch_1/warm_start/dispatch.zip+greedy@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/global/evaluation.csv",
     "greedy+/work/runs/l3_global/maskable_ppo/routing_1/warm_start/routing.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/level4/evaluation.csv",
     "greedy+/work/runs/l4_ws20/maskable_ppo/routing_1/warm_start/routing.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/level4/evaluation.csv",
     "greedy+/work/runs/l4_ws20/maskable_ppo/routing_1/best_model.zip@shield"): TRAINED_ELSEWHERE,
    ("ppo_credit/train/evaluation.csv",
     "greedy+/work/runs/l3_global/maskable_ppo/routing_1/warm_start/routing.zip@shield"): TRAINED_ELSEWHERE,
}
#: Models that records name where they were trained or first kept, and that the repository holds elsewhere now (`make
#: joint_probe` copies the clone; the shipped maze models moved from results/maze/ into the package, sb3_flatland.models).
COMMITTED_AS = {"logs/probe/bc/joint_edges_recovering_1/timestep.zip": "results/joint_ppo/clone.zip",
                "results/maze/dispatch.zip": "sb3_flatland/models/maze_dispatch.zip",
                "results/maze/routing.zip": "sb3_flatland/models/maze_routing.zip"}
#: A run folder's evaluation (written by scripts/train_sb3.py at training time) names the run's models where they were
#: trained; the folder keeps copies: ``{file: {named: committed}}``.
RUN_COPIES = {
    "hierarchical_level1/evaluation.csv": {  # the fresh-clone check (/tmp/run6) and the run itself
        "/tmp/run6/logs/maskable_ppo/dispatch_1/best_model.zip": "results/hierarchical_level1/best_model.zip",
        "logs/maskable_ppo/dispatch_1/best_model.zip": "results/hierarchical_level1/best_model.zip"},
    "joint_ppo/evaluation.csv": {
        "logs/ppo_joint/maskable_ppo/timestep_1/best_model.zip": "results/joint_ppo/best_model.zip"},
    "make_run/evaluation.csv": {
        "/tmp/fresh2/logs/maskable_ppo/routing_1/best_model.zip": "results/make_run/best_model.zip",
        "/tmp/fresh2/logs/maskable_ppo/routing_1/warm_start/routing.zip": "results/make_run/warm_start/routing.zip"},
    "make_run_plan/evaluation.csv": {
        "/tmp/fresh_run/logs/maskable_ppo/routing_1/best_model.zip": "results/make_run_plan/best_model.zip",
        "/tmp/fresh_run/logs/maskable_ppo/routing_1/warm_start/routing.zip": "results/make_run_plan/warm_start/routing.zip"},
    "make_run_level1/evaluation.csv": {
        "/tmp/fresh/logs/maskable_ppo/routing_1/best_model.zip": "results/make_run_level1/best_model.zip",
        "/tmp/fresh/logs/maskable_ppo/routing_1/warm_start/routing.zip": "results/make_run_level1/warm_start/routing.zip"},
    "monolithic_level1/evaluation.csv": {
        "logs/maskable_ppo/monolithic_1/best_model.zip": "results/monolithic_level1/best_model.zip"},
    "tree_lstm_level1/evaluation.csv": {
        "logs/maskable_ppo/monolithic_2/best_model.zip": "results/tree_lstm_level1/best_model.zip"},
    "routing_level1/evaluation.csv": {
        "/tmp/trainclone/logs/maskable_ppo/routing_1/best_model.zip": "results/routing_level1/best_model.zip"},
    "ppo_credit/dispatch_global/evaluation.csv": {
        "/work/runs/d3_global/maskable_ppo/dispatch_1/best_model.zip": "results/ppo_credit/dispatch_global/best_model.zip"},
    "ppo_credit/dispatch_train/evaluation.csv": {
        "/work/runs/d3_train/maskable_ppo/dispatch_1/best_model.zip": "results/ppo_credit/dispatch_train/best_model.zip"},
    "ppo_credit/global/evaluation.csv": {
        "/work/runs/l3_global/maskable_ppo/routing_1/best_model.zip": "results/ppo_credit/global/best_model.zip"},
    "ppo_credit/train/evaluation.csv": {
        "/work/runs/l3_train/maskable_ppo/routing_1/best_model.zip": "results/ppo_credit/train/best_model.zip"},
}
#: Records made before holding decisions existed (890f048): a name without a decision set ran under the paper's set,
#: the default then.
PAPER_SET_FILES = {"hierarchical_level1/evaluation.csv", "monolithic_level1/evaluation.csv",
                   "routing_level1/evaluation.csv", "tree_lstm_level1/evaluation.csv"}
#: Rows re-played besides the cheapest and the sample: ``{file: [(controller, level, seed)]}``.
MORE_ROWS = {
    "routing_level1/evaluation.csv": [("greedy+/tmp/trainclone/logs/maskable_ppo/routing_1/best_model.zip", "1", 0),
                                      ("greedy+/tmp/trainclone/logs/maskable_ppo/routing_1/best_model.zip", "1", 13)],
    "optuna/routing_ppo_tpe_test.csv": [("greedy+results/optuna/routing_ppo_tpe_best_model.zip", "1", 0),
                                        ("greedy+results/optuna/routing_ppo_tpe_best_model.zip", "1", 21)],
    "joint_ppo/evaluation.csv": [("logs/ppo_joint/maskable_ppo/timestep_1/best_model.zip", "2", 4)],
}


def _csv_files() -> list[str]:
    """The CSV files under results/ that git tracks (a run in progress may write others there), relative to it; all of
    them outside a git checkout."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--", "."], cwd=RESULTS, capture_output=True, text=True,
                             check=True).stdout
        names = [n for n in out.split("\0") if n.endswith(".csv")]
    except (OSError, subprocess.CalledProcessError):
        names = []
    return sorted(names or (str(p.relative_to(RESULTS)) for p in RESULTS.rglob("*.csv")))


def _matches(name: str, patterns) -> list[str]:
    return [p for p in patterns if fnmatch.fnmatchcase(name, p)]


def not_replayed(name: str, controller: str) -> list[tuple]:
    """The entries of ``NOT_REPLAYED`` that name ``controller`` of ``results/NAME``."""
    return [k for k in NOT_REPLAYED if k[0] == name and fnmatch.fnmatchcase(controller, k[1])]


def _is_records(name: str) -> bool:
    """A table of per-episode records: the key columns, then every metric this version writes or the version before
    it wrote."""
    with (RESULTS / name).open(newline="") as f:
        header = next(csv.reader(f), [])
    older = [k for k in FIELDS if k not in ("n_shield_holds", "stuck_rate")]
    return header[:3] == ["controller", "level", "seed"] and set(older) <= set(header)


CSV_FILES = _csv_files()
RECORDS_FILES = [n for n in CSV_FILES if _is_records(n)]
REPLAYED_FILES = [n for n in RECORDS_FILES if not _matches(n, NOT_REPLAYED_FILES)]
#: The seeded sample is drawn from the top-level records files.
SAMPLED_FILES = [n for n in REPLAYED_FILES if "/" not in n]


def _cheapest(rows: list[dict]) -> dict:
    """The row of fewest trains (then the lowest level, then the shortest recorded wall time)."""
    return min(rows, key=lambda r: (r["n_trains"], r["level"], r["wall_time_s"], r["seed"]))


def cheapest_rows(name: str) -> list[dict]:
    """Every re-playable controller's cheapest row in ``results/NAME``."""
    by_controller: dict[str, list[dict]] = {}
    for r in read_records(RESULTS / name):
        by_controller.setdefault(r["controller"], []).append(r)
    return [_cheapest(rows) for c, rows in by_controller.items() if not not_replayed(name, c)]


def sampled_rows(name: str) -> list[dict]:
    """``SAMPLE`` rows per controller family of ``results/NAME``, drawn by a generator seeded with the file's name."""
    by_family: dict[str, list[dict]] = {}
    for r in read_records(RESULTS / name):
        if not_replayed(name, r["controller"]):
            continue
        by_family.setdefault(method_family(split_controller_name(r["controller"])[0]), []).append(r)
    out = []
    for family, rows in sorted(by_family.items()):
        rows = sorted(rows, key=lambda r: (float(r["wall_time_s"]), r["controller"], r["level"], r["seed"]))
        pool = rows[:max(POOL, sum(float(r["wall_time_s"]) <= CHEAP_S for r in rows))]
        out += random.Random(f"{name}:{family}").sample(pool, min(SAMPLE, len(pool)))
    return out


def replayed_rows(name: str) -> list[dict]:
    """The rows of ``results/NAME`` re-played: every controller's cheapest, the sample, ``MORE_ROWS``; each once."""
    rows = read_records(RESULTS / name)
    more = [r for r in rows if (r["controller"], r["level"], r["seed"]) in set(MORE_ROWS.get(name, ()))]
    picked = cheapest_rows(name) + (sampled_rows(name) if name in SAMPLED_FILES else []) + more
    return list({(r["controller"], r["level"], r["seed"]): r for r in picked}.values())


def _task(name: str, row: dict) -> tuple:
    """``(spec, level, seed, options)`` of a row as :func:`~sb3_flatland.evaluation.evaluate_episode` re-plays it."""
    spec, options = split_controller_name(row["controller"])
    for named, committed in {**COMMITTED_AS, **RUN_COPIES.get(name, {})}.items():
        spec = spec.replace(named, committed)
    if name in PAPER_SET_FILES and options.decision_set == SimOptions().decision_set:
        options = SimOptions("decision_points", options.shield)
    return (spec, row["level"], row["seed"], options)


def expected(row: dict) -> dict:
    """Every metric field of a record. A file written before the shield existed, or a row of such a file that a later
    run extended with the column (left empty), has no holds to count: 0; its stuck rate comes from its counts
    (:func:`~sb3_flatland.evaluation.read_records`)."""
    out = {k: row[k] for k in FIELDS if k in row}
    holds = out.get("n_shield_holds", float("nan"))
    out["n_shield_holds"] = 0 if holds != holds else holds
    return out


@pytest.fixture(scope="module")
def reproduced() -> dict[tuple, dict]:
    """Every re-played row re-run on two worker processes of one torch thread each (as the evaluator runs them; with
    torch's default threads two workers took twice as long as one): ``{(file, controller, level, seed): metrics}``."""
    wanted: dict[tuple, list[tuple]] = {}  # a row of two files (the same controller, level, seed) runs once
    cost: dict[tuple, float] = {}  # recorded wall time: the longest first keeps both workers busy to the end
    for name in REPLAYED_FILES:
        for r in replayed_rows(name):
            task = _task(name, r)
            wanted.setdefault(task, []).append((name, r["controller"], r["level"], r["seed"]))
            cost[task] = max(cost.get(task, 0.0), float(r["wall_time_s"]))
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(RESULTS.parent)  # the specs name checkpoints relative to the repository
        mp.setenv("NPY_DISABLE_CPU_FEATURES", RECORDS_CPU)  # the spawned workers import numpy afresh
        for rec in run_tasks(_evaluate_task, list(wanted), workers=2, initializer=init_worker, order=lambda t: -cost[t]):
            spec, options = split_controller_name(rec.controller)
            for key in wanted[(spec, rec.level, rec.seed, options)]:
                out[key] = rec.metrics.as_dict()
    return out


def test_the_workers_replay_without_numpys_avx512_kernels():
    """Level 4 seed 992 is the episode that tells the two apart (RECORDS_CPU); with them off it has the records' 134.
    (Two tasks on two workers: a single task would run in this process, whose numpy has chosen its kernels.)"""
    recorded = {r["seed"]: r["max_episode_steps"] for r in read_records(RESULTS / "information_probe.csv")
                if r["level"] == "4"}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NPY_DISABLE_CPU_FEATURES", RECORDS_CPU)
        steps = dict(run_tasks(_max_episode_steps, [(4, 992), (4, 981)], workers=2, initializer=init_worker))
    assert steps == {992: 134, 981: 125} == {s: recorded[s] for s in steps}


def _max_episode_steps(task: tuple) -> int:
    from sb3_flatland.levels import get_level, make_env

    return task[1], make_env(get_level(task[0]), task[1])._max_episode_steps


def test_every_csv_table_is_replayed_or_named():
    for name in CSV_FILES:
        if name in RECORDS_FILES:
            assert not _matches(name, NOT_RECORDS), name
        else:
            assert _matches(name, NOT_RECORDS), f"results/{name} is neither records nor named in NOT_RECORDS"
    for pattern in [*NOT_RECORDS, *NOT_REPLAYED_FILES]:  # no stale entry
        assert any(fnmatch.fnmatchcase(n, pattern) for n in CSV_FILES), pattern
    assert {"baselines.csv", "takeover.csv", "routing_level1/evaluation.csv", "ppo_credit/train/evaluation.csv"} \
        <= set(REPLAYED_FILES)


def test_every_controller_of_every_replayed_file_is_replayed_or_named():
    listed = set()
    for name in REPLAYED_FILES:
        rows = read_records(RESULTS / name)
        controllers = {r["controller"] for r in rows}
        replayed = {r["controller"] for r in cheapest_rows(name)}
        named = {c for c in controllers if not_replayed(name, c)}
        assert replayed | named == controllers and not replayed & named, name
        listed |= {k for c in named for k in not_replayed(name, c)}
        for r in cheapest_rows(name):  # the cheapest: no row of the controller has fewer trains or a lower level
            assert all((o["n_trains"], o["level"]) >= (r["n_trains"], r["level"]) for o in rows
                       if o["controller"] == r["controller"])
        for spec, _, _, _ in (_task(name, r) for r in replayed_rows(name)):  # every model it names is committed
            for part in spec.replace(":", "+").replace(">", "+").split("+"):
                if part.endswith((".zip", ".judge")):
                    assert (RESULTS.parent / part).exists(), (name, part)
    assert listed == set(NOT_REPLAYED)  # no stale entry
    assert set(MORE_ROWS) <= set(REPLAYED_FILES) and set(RUN_COPIES) <= set(REPLAYED_FILES)
    assert PAPER_SET_FILES <= set(REPLAYED_FILES)


def test_the_sample_covers_every_family_of_every_top_level_records_file():
    for name in SAMPLED_FILES:
        rows = read_records(RESULTS / name)
        families = {method_family(split_controller_name(r["controller"])[0]) for r in rows}
        sample = sampled_rows(name)
        keys = [(r["controller"], r["level"], r["seed"]) for r in sample]
        assert keys == [(r["controller"], r["level"], r["seed"]) for r in sampled_rows(name)]  # seeded
        assert len(set(keys)) == len(keys)
        for family in families:
            assert sum(method_family(split_controller_name(r["controller"])[0]) == family for r in sample) >= SAMPLE, (name, family)


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN (no train arrived: no delay); what the other modules that re-play records compare by."""
    return (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)) or a == b


def differences(row: dict, metrics: dict) -> list[tuple]:
    """``(field, recorded, re-played)`` of every metric field that differs (NaN equals NaN: no train arrived)."""
    return [(k, v, metrics[k]) for k, v in expected(row).items() if not _same(v, metrics[k])]


def test_differences_see_every_field():
    row = next(r for r in read_records(RESULTS / "shield.csv") if r["n_arrived"] > 0)
    same = {k: row[k] for k in FIELDS}
    assert differences(row, same) == []
    for k in FIELDS:
        changed = {**same, k: same[k] + 1}
        assert [d[0] for d in differences(row, changed)] == [k]
    older = {k: v for k, v in row.items() if k != "n_shield_holds"}  # a file before the shield: no holds
    assert differences(older, {**same, "n_shield_holds": 0}) == []
    assert [d[0] for d in differences(older, {**same, "n_shield_holds": 3})] == ["n_shield_holds"]


@pytest.mark.parametrize("name", REPLAYED_FILES)
def test_replayed_rows_reproduce(name, reproduced):
    found = []
    for r in replayed_rows(name):
        diff = differences(r, reproduced[(name, r["controller"], r["level"], r["seed"])])
        if diff:
            found.append((r["controller"], r["level"], r["seed"], r["git_rev"], diff))
    assert found == []


def test_the_papers_maze_agent_carries_its_training_settings():
    from sb3_flatland.registry import make_controller
    from sb3_flatland.controllers.guarded import GuardedDispatcher
    from sb3_flatland.models import model_path
    from sb3_flatland.training.sb3 import checkpoint_decision_set

    maze = make_controller("maze_paper")
    assert isinstance(maze.dispatcher, GuardedDispatcher)  # validated, and so shipped, within the dispatch guard
    assert maze.router.mapf_layout == "look_through"
    for layer in ("dispatch", "routing"):
        assert checkpoint_decision_set(model_path(f"maze_paper_{layer}")) == "signals"
        assert (RESULTS / "maze" / f"{layer}_command.txt").exists() and (RESULTS / "maze" / f"{layer}_curve.md").exists()
