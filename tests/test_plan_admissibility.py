"""How often the shield masks a planner's own moves (sb3_flatland.commands.plan_admissibility): the count it reports is
the planner's own counter, a run resumes, and bad input gets one line and exit code 2."""

from __future__ import annotations

import csv

import pytest

from sb3_flatland.commands import plan_admissibility as cmd
from sb3_flatland.controllers.pp_decisions import PPDecisionController
from sb3_flatland.evaluation import run_episode
from sb3_flatland.levels import make_env
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator


def _rows(path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_play_counts_the_planners_masked_moves_and_nothing_without_the_shield():
    planner = PPDecisionController()
    m = run_episode(planner, Simulator(make_env(2, 5), options=SimOptions(shield=True)))
    row = cmd.play("pp_decisions", "2", 5, shield=True)
    assert (row["planned_moves_masked"], row["n_shield_holds"], row["success_rate"]) == \
        (planner.masked_moves, m.n_shield_holds, m.success_rate)
    free = cmd.play("pp_decisions", "2", 5, shield=False)
    assert (free["planned_moves_masked"], free["n_shield_holds"], free["shield"]) == (0, 0, 0)


def test_a_run_writes_one_row_per_episode_and_resumes(tmp_path, capsys):
    out = tmp_path / "adm"
    args = ["--controller", "pp_decisions", "--levels", "0", "--seeds", "2", "--unshielded", "--out", str(out)]
    assert cmd.main(args) == 0
    rows = _rows(out.with_suffix(".csv"))
    assert sorted((r["seed"], r["shield"]) for r in rows) == [("900", "0"), ("900", "1"), ("901", "0"), ("901", "1")]
    assert all(r["planned_moves_masked"] == "0" for r in rows if r["shield"] == "0")
    md = out.with_suffix(".md").read_text()
    assert "| 0 | pp_decisions | 2 |" in md and "| 0 | pp_decisions@shield | 2 |" in md
    assert cmd.main(args + ["--seeds", "3"]) == 0  # only seed 902 is played
    assert len(_rows(out.with_suffix(".csv"))) == 6


@pytest.mark.parametrize("bad, message", [
    (["--controller", "greedy"], "is not a planner answering decisions"),
    (["--controller", "no_such_thing"], "no_such_thing"),
    (["--levels", "17"], "17"),
    (["--seeds", "0"], "--seeds"),
])
def test_bad_input_is_one_line_and_exit_code_2(bad, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cmd.main(bad + ["--out", str(tmp_path / "adm")])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1 and message in err
    assert not (tmp_path / "adm.csv").exists()
