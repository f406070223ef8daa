"""The information probe's command (sb3_flatland.commands.information_probe): its reports rewritten from the committed
records alone (--report-only), and its refusals."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sb3_flatland.analysis.information_probe import (
    PROBE_OPTIONS, InformationProbeError, check_expert, check_variants, collect_episode, make_expert,
)
from sb3_flatland.commands import information_probe as command
from sb3_flatland.evaluation import evaluate_episode
from sb3_flatland.planning.problem import Rescheduling

RESULTS = Path(__file__).resolve().parent.parent / "results"
ARGS = ["--levels", "2-4", "--train-seeds", "60", "--test-seeds", "20", "--rollout-seeds", "20", "--report-only"]


def _tables(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("|")]


def test_report_only_rewrites_both_reports_from_the_records(tmp_path):
    for name in ("information_probe.csv", "information_probe_heldout.csv"):
        shutil.copy(RESULTS / name, tmp_path / name)
    assert command.main(ARGS + ["--out", str(tmp_path / "information_probe")]) == 0
    for name in ("information_probe.md", "information_probe_heldout.md"):
        assert _tables((tmp_path / name).read_text()) == _tables((RESULTS / name).read_text()), name
    # One variant: its rows and the baselines' only.
    assert command.main(ARGS + ["--variants", "paper", "--out", str(tmp_path / "information_probe")]) == 0
    rows = {line.split(" | ")[0].strip("| ") for line in _tables((tmp_path / "information_probe.md").read_text())}
    assert {r for r in rows if r.startswith("probe:")} == {"probe:paper@shield"}


@pytest.mark.parametrize("args, needle", [
    (ARGS, "--report-only needs"),
    (["--variants", "paper+telepathy", "--report-only"], "unknown probe variant(s) 'paper+telepathy'"),
    (["--train-seeds", "90", "--test-seeds", "20", "--rollout-seeds", "20", "--report-only"], "validation seeds"),
    (["--speed-profiles", "constant", "slow", "--report-only"], "unknown --speed-profile 'slow'"),
])
def test_bad_input_is_one_line_and_exit_code_2(args, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        command.main(args + ["--out", str(tmp_path / "nothing")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and needle in err[0], err


def test_check_variants_names_the_unknown_ones():
    assert check_variants(["paper", "paper+forecast"]) == ["paper", "paper+forecast"]
    with pytest.raises(InformationProbeError, match="'nope'") as exc:
        check_variants(["paper", "nope"])
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize("expert, needle", [
    ("greedy", "must be a planner answering both layers"),
    ("pp_decisions_dispatcher", "unknown controller"),
])
def test_an_expert_that_is_not_a_planner_of_both_layers_is_refused(expert, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        command.main(["--expert", expert, "--report-only", "--out", str(tmp_path / "nothing")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and needle in err[0], err


def test_a_probe_folder_holds_one_experts_episodes(tmp_path):
    assert check_expert(tmp_path / "a", "rescheduler") == "rescheduler"
    assert (tmp_path / "a" / "expert.txt").read_text() == "rescheduler\n"
    assert check_expert(tmp_path / "a", "rescheduler") == "rescheduler"  # resumed with the same expert
    with pytest.raises(InformationProbeError, match="holds the probe of expert 'rescheduler', not 'pp_decisions'"):
        check_expert(tmp_path / "a", "pp_decisions")
    # A folder of episodes from before the option is pp_decisions'.
    (tmp_path / "b" / "episodes").mkdir(parents=True)
    with pytest.raises(InformationProbeError, match="expert 'pp_decisions', not 'rescheduler'"):
        check_expert(tmp_path / "b", "rescheduler")
    assert isinstance(make_expert("rescheduler").planner.rescheduling, Rescheduling)


def test_an_episode_records_its_expert_and_the_experts_own_answers(tmp_path):
    path = collect_episode(0, 900, tmp_path, expert="rescheduler")
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        labels = z["dispatch__label"]
    assert meta["expert"] == "rescheduler" and meta["level"] == "0" and meta["seed"] == 900
    # The labels are the expert's answers: its episode delivers what the rescheduler delivers alone.
    alone = evaluate_episode("rescheduler", 0, 900, options=PROBE_OPTIONS).metrics
    assert meta["metrics"]["success_rate"] == alone.success_rate and len(labels) > 0


def test_a_bad_final_level_is_one_line_and_exit_code_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        command.main(["--final-levels", "nine", "--report-only", "--out", str(tmp_path / "nothing")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "nine" in err[0], err
