"""Suite-wide settings: the summary line that counts tests of behaviour apart from doc checks, and the ``slow`` marker
that ``make test-fast`` leaves out."""

from __future__ import annotations

import ast
import re
from functools import lru_cache
from pathlib import Path

import pytest

#: Tests marked ``slow``, by what makes them slow: ``make test-fast`` runs the others (``-m "not slow"``), ``make test``
#: all of them. A file alone: every test in it; ``file::name``: that test, every parametrization of it. An entry that
#: names no collected test fails the collection (a renamed test would otherwise move into the fast loop unnoticed).
#: Besides these, every test that starts a Python process (``subprocess`` or ``sys.executable`` in the test, its
#: fixtures or the module's helpers it calls: a script's command line, seconds of start-up each) is slow, and so is a
#: doc example that trains (calls ``.learn(``).
SLOW = {
    # re-play records
    "test_results.py", "test_behaviour_check.py", "test_installed.py",
    # install (a venv with RLlib)
    "test_rllib_example.py",
    # tune
    "test_tune.py", "test_judge.py::test_tuning_plays_the_grid_keeps_the_best_per_level_and_resumes",
    # train (SB3 learn(), behavioural cloning, DAgger, the recipe, the judge's loop, the scripts that train)
    "test_train_cli.py", "test_train_bc.py", "test_bc.py", "test_recipe.py", "test_ablation.py",
    "test_envs.py::test_short_maskable_ppo_learn_save_reload_predict",
    "test_nets.py::test_maskable_ppo_learns_saves_and_reloads",
    "test_tree_lstm.py::test_maskable_ppo_on_monolithic_view_learns_saves_and_reloads",
    "test_train_credit.py::test_train_credit_ppo_learns_with_one_chain_per_train",
    "test_train_credit.py::test_per_train_credit_refusals",
    "test_train_credit.py::test_train_sb3_builds_the_per_train_model_from_credit_and_validates_at_eval_freq",
    "test_train_credit.py::test_a_resumed_run_keeps_its_credit_and_validation_period",
    "test_joint.py::test_a_cloned_joint_model_loads_in_maskable_ppo_drives_an_episode_and_fine_tunes",
    "test_joint.py::test_a_joint_model_needs_the_datasets_slot_count",
    "test_joint.py::test_the_timestep_view_is_cloned_into_the_joint_policy_only",
    "test_judge.py::test_fit_separates_a_separable_outcome_and_saves_and_loads",
    "test_judge.py::test_a_short_run_writes_its_rounds_and_resumes",
    # other processes: a Ray cluster, worker pools
    "test_parallel.py", "test_evaluation.py::test_evaluate_with_workers_matches_serial",
    "test_takeover.py::test_records_of_workers_equal_records_in_process",
    # re-play episodes through Flatland's own evaluator
    "test_flatland_tools.py::test_flatland_replays_our_trajectory",
    # many episodes or long ones: tree search over whole episodes, seed sweeps (the fast loop keeps
    # test_shield_cases.py's and test_properties.py's), every results file's tables, Flatland's renderer
    "test_mcts.py::test_mcts_online_shares_the_searches_of_one_timestep_and_plays_the_same_episode",
    "test_mcts.py::test_replaying_repeated_timesteps_gives_the_same_search",
    "test_shield.py::test_random_under_the_shield_never_deadlocks",
    "test_tables.py::test_results_tables_are_their_records",
    "test_evaluation.py::test_render_gif", "test_multi_agent.py::test_render_returns_a_frame",
}
#: What starts a Python process in a test module.
SPAWNS = re.compile(r"\bsubprocess\b|\bsys\.executable\b")


@lru_cache(maxsize=None)
def _spawning(path: Path) -> frozenset[str]:
    """The module-level functions of a test module (tests, fixtures, helpers) that start a Python process, directly
    or through another of them."""
    source = path.read_text()
    funcs = {n.name: n for n in ast.parse(source).body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    calls = {name: {c.func.id for c in ast.walk(f) if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)}
             for name, f in funcs.items()}
    found = {name for name, f in funcs.items() if SPAWNS.search(ast.get_source_segment(source, f) or "")}
    while True:
        more = {name for name in funcs if name not in found and calls[name] & found}
        if not more:
            return frozenset(found)
        found |= more


def _trains_in_doc_example(item: pytest.Item) -> bool:
    blocks = getattr(getattr(item, "module", None), "BLOCKS", None)
    index = getattr(getattr(item, "callspec", None), "params", {}).get("index")
    return blocks is not None and index is not None and ".learn(" in blocks[index][1]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    files = {item.path.name for item in items}
    for item in items:
        name = getattr(item, "originalname", item.name)
        hit = [k for k in (item.path.name, f"{item.path.name}::{name}") if k in SLOW]
        spawning = _spawning(item.path) if item.path.suffix == ".py" else frozenset()
        if hit or name in spawning or spawning.intersection(getattr(item, "fixturenames", ())) \
                or _trains_in_doc_example(item):
            item.add_marker(pytest.mark.slow)
    # Against the modules, not the items: a run of some of a module's tests (test ids, -k) collects the others not.
    modules = {item.path.name: getattr(item, "module", None) for item in items}
    stale = sorted(k for k in SLOW if "::" in k and k.split("::")[0] in files
                   and not hasattr(modules[k.split("::")[0]], k.split("::")[1]))
    if stale:
        raise pytest.UsageError(f"tests/conftest.py SLOW names tests that do not exist: {', '.join(stale)}")


def pytest_terminal_summary(terminalreporter) -> None:
    passed = terminalreporter.stats.get("passed", [])
    doc = sum(1 for r in passed if "doc" in r.keywords)
    failed = len(terminalreporter.stats.get("failed", [])) + len(terminalreporter.stats.get("error", []))
    behaviour = len(passed) - doc
    terminalreporter.write_line(f"passed: {behaviour} test{'s' * (behaviour != 1)} of behaviour, "
                                f"{doc} doc check{'s' * (doc != 1)}"
                                + (f"; {failed} failed" if failed else ""))
