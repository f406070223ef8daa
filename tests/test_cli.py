"""scripts/evaluate.py: outputs on a tiny run; bad input is one line on stderr and exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sb3_flatland.evaluation import read_records

ROOT = Path(__file__).resolve().parent.parent
EVALUATE = ROOT / "scripts" / "evaluate.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EVALUATE), *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_evaluate_writes_csv_md_png(tmp_path):
    out = tmp_path / "ev"
    res = run("--controller", "greedy", "dla", "--levels", "0", "--seeds", "2", "--out", str(out), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert "| 0 | greedy | 2 |" in res.stdout and "| 0 | dla | 2 |" in res.stdout
    md = out.with_suffix(".md").read_text()
    assert "git revision" in md and "scripts/evaluate.py --controller greedy dla" in md
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert len(out.with_suffix(".csv").read_text().strip().splitlines()) == 1 + 4


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--controller", "nope"], "unknown controller 'nope'"),
        (["--levels", "9"], "unknown level 9"),
        (["--levels", "x"], "bad level 'x'"),
        (["--levels", "3-1"], "bad level range"),
        (["--seeds", "-2"], "must be >= 1"),
        (["--seeds", "1.5"], "not an integer"),
        (["--render", "out.png"], "must end in .gif"),
        (["--decision-set", "junctions"], "unknown --decision-set 'junctions'; known: signals"),
        (["--speed-profile", "warp"], "unknown --speed-profile 'warp'; known: constant, fractional"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, needle, tmp_path):
    res = run(*args, "--out", str(tmp_path / "x"))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr


def test_recorded_command_line_is_quoted_and_names_the_script():
    from sb3_flatland.cli import command_line

    assert command_line(str(EVALUATE), ["--controller", "greedy", "--label", "a b=c"]) == (
        "python scripts/evaluate.py --controller greedy --label 'a b=c'")


def test_key_value_pairs(capsys):
    from sb3_flatland.cli import key_value_pairs

    assert key_value_pairs("p", "--run", ["a=x", "b=y=z", "a=w"], "LABEL=DIR") == {"a": "w", "b": "y=z"}
    with pytest.raises(SystemExit) as exc:
        key_value_pairs("p", "--run", ["a="], "LABEL=DIR")
    assert exc.value.code == 2 and capsys.readouterr().err == "p: error: --run 'a=' must be LABEL=DIR\n"


def test_a_speed_profile_names_the_levels_of_the_records_and_they_resolve_again(tmp_path):
    from sb3_flatland.levels import LEVELS, get_level

    out = tmp_path / "fractional"
    res = run("--controller", "greedy", "--levels", "0", "--seeds", "1", "--speed-profile", "fractional", "--out", str(out),
              "--no-progress")
    assert res.returncode == 0, res.stderr
    (row,) = read_records(out.with_suffix(".csv"))
    assert row["level"] == "0-fractional"
    level = get_level(row["level"])
    assert level == LEVELS[0].with_speed_profile("fractional") and sorted(level.speeds) == [0.25, 1 / 3, 0.5, 1.0]
    assert get_level("level2-constant").speeds == {1.0: 1.0}
