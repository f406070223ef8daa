"""scripts/rename_controller.py (sb3_flatland.commands.rename_controller): a controller renamed where it stands as a
controller name in records and in the lines a script wrote of a report, every other byte kept."""

from __future__ import annotations

import pytest

from sb3_flatland.commands import rename_controller as command

RECORDS = (
    "controller,level,seed,success_rate,git_rev\r\n"
    "maze,0,0,1.0,abc\r\n"
    "maze@shield,4,1,0.5,maze\r\n"
    '"mcts(2,10,0.9):maze",2,3,0.25,abc\r\n'
    "results/maze/dispatch.zip+results/maze/routing.zip,0,0,1.0,abc\r\n"
    "guarded:pp_decisions+sb3_flatland/models/maze_routing.zip,1,2,0.75,abc\r\n"
)
REPORT = (
    "# Evaluation: maze, results/maze/dispatch.zip on levels 0\n"
    "\n"
    "The maze agent, as the paper has it.\n"
    "| 0 | maze@shield | 50 | 0.84 |\n"
    "- command: `python scripts/evaluate.py --controller maze --out results/maze_agent`\n"
)


def test_only_controller_names_are_renamed_and_every_other_byte_is_kept(tmp_path):
    records, report = tmp_path / "r.csv", tmp_path / "r.md"
    records.write_bytes(RECORDS.encode())
    report.write_text(REPORT)
    log = tmp_path / "RENAMES.md"
    assert command.main(["maze", "maze_paper", str(records), str(report), "--log", str(log)]) == 0
    assert records.read_bytes().decode() == RECORDS.replace("maze,0", "maze_paper,0", 1).replace(
        "maze@shield", "maze_paper@shield").replace(":maze\"", ":maze_paper\"")
    assert report.read_text() == (
        "# Evaluation: maze_paper, results/maze/dispatch.zip on levels 0\n\nThe maze agent, as the paper has it.\n"
        "| 0 | maze_paper@shield | 50 | 0.84 |\n"
        "- command: `python scripts/evaluate.py --controller maze_paper --out results/maze_agent`\n")
    rows = [line for line in log.read_text().splitlines() if line.startswith("| `maze`")]
    assert len(rows) == 1 and f"`{records}`, `{report}`" in rows[0]


@pytest.mark.parametrize("new, files, needle", [
    ("nobody", ["r.csv"], "'nobody' is not a registered controller"),
    ("maze_paper", ["missing.csv"], "missing.csv"),
    ("maze_paper", ["plain.csv"], "not a records file"),
])
def test_bad_input_is_one_line_and_exit_code_2(new, files, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "r.csv").write_bytes(RECORDS.encode())
    (tmp_path / "plain.csv").write_text("name,value\nmaze,1\n")
    with pytest.raises(SystemExit) as exc:
        command.main(["maze", new, *files, "--log", str(tmp_path / "log.md")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and needle in err[0], err
    assert (tmp_path / "r.csv").read_bytes() == RECORDS.encode() and not (tmp_path / "log.md").exists()
