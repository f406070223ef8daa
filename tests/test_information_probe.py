"""The information probe's command (sb3_flatland.commands.information_probe): its reports rewritten from the committed
records alone (--report-only), and its refusals."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from sb3_flatland.analysis.information_probe import InformationProbeError, check_variants
from sb3_flatland.commands import information_probe as command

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
