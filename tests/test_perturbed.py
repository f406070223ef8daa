"""perturbed(EPS,MODE,LAYERS,KINDS):SPEC and scripts/expert_robustness.py: which answers are replaced, by what,
deterministically; the robustness table; bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sb3_flatland.registry import make_controller
from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.perturbed import PerturbedController, replacement_kind
from sb3_flatland.errors import PerturbationError, UnknownNameError
from sb3_flatland.evaluation import read_records
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parent.parent
D, R = DecisionKind.DISPATCH, DecisionKind.ROUTING
P, V, S = int(RoutingAction.PLANNED), int(RoutingAction.DEVIATE), int(RoutingAction.STOP)
GO, WAIT = int(DispatchAction.DISPATCH), int(DispatchAction.WAIT)


class Fixed(Controller):
    """Answers every dispatch decision with ``dispatch`` and every routing decision with ``routing``."""

    def __init__(self, dispatch: int, routing: int) -> None:
        self.answers = {D: dispatch, R: routing}

    def act(self, sim, decisions):
        return {d.handle: self.answers[d.kind] for d in decisions}


#: Train 0 off the map with a choice, 1 on a switch (all three actions), 2 at a holding decision (no Deviate),
#: 3 with a single allowed action (never replaced).
DECISIONS = [Decision(0, D, np.array([True, True])), Decision(1, R, np.array([True, True, True])),
             Decision(2, R, np.array([True, False, True])), Decision(3, R, np.array([True, False, False]))]


@pytest.fixture(scope="module")
def sim():
    return Simulator.from_level(0, seed=0)


@pytest.mark.parametrize("kind, base, other, expected", [
    (D, GO, WAIT, "delay"), (D, WAIT, GO, "go"), (D, GO, GO, None),
    (R, P, S, "delay"), (R, V, S, "delay"), (R, S, P, "go"), (R, S, V, "go"), (R, P, V, "deviate"), (R, V, P, "deviate"),
    (R, S, S, None),
])
def test_replacement_kind(kind, base, other, expected):
    assert replacement_kind(kind, base, other) == expected


def test_epsilon_one_flips_every_decision_with_a_choice(sim):
    c = PerturbedController(Fixed(GO, P), 1.0)
    c.reset(sim)
    answers = c.act(sim, DECISIONS)
    assert answers[0] == WAIT and answers[2] == S and answers[3] == P  # the only other action; a single one stays
    assert answers[1] in (V, S)
    assert sum(c.replaced.values()) == 3 and c.replaced["delay"] >= 2


def test_kinds_and_layers_restrict_the_replacements(sim):
    c = PerturbedController(Fixed(GO, P), 1.0, kinds=["deviate"])
    c.reset(sim)
    assert c.act(sim, DECISIONS) == {0: GO, 1: V, 2: P, 3: P}  # only train 1 can deviate
    assert c.replaced == {"delay": 0, "go": 0, "deviate": 1}
    c = PerturbedController(Fixed(WAIT, S), 1.0, kinds=["go"], layers="dispatch")
    c.reset(sim)
    assert c.act(sim, DECISIONS) == {0: GO, 1: S, 2: S, 3: S}


def test_epsilon_zero_is_the_base_and_draws_repeat_per_episode(sim):
    c = PerturbedController(Fixed(GO, P), 0.0)
    c.reset(sim)
    assert c.act(sim, DECISIONS) == {0: GO, 1: P, 2: P, 3: P}
    c = PerturbedController(Fixed(GO, P), 0.5, mode="random")
    draws = []
    for _ in range(2):
        c.reset(sim)
        draws.append([c.act(sim, DECISIONS) for _ in range(20)])
    assert draws[0] == draws[1]  # seeded by the episode's map
    assert any(a != {0: GO, 1: P, 2: P, 3: P} for a in draws[0])


def test_a_perturbed_episode_is_the_same_in_every_run():
    from sb3_flatland.evaluation import evaluate_episode

    a = evaluate_episode("perturbed(0.5):conflict_aware", 0, 3).metrics.as_dict()
    b = evaluate_episode("perturbed(0.5):conflict_aware", 0, 3).metrics.as_dict()
    base = evaluate_episode("conflict_aware", 0, 3).metrics.as_dict()
    assert a == b and a != base


@pytest.mark.parametrize("spec, error, needle", [
    ("perturbed(x):greedy", UnknownNameError, "epsilon 'x' is not a number"),
    ("perturbed:greedy", UnknownNameError, "expected perturbed(EPS[,MODE[,LAYERS[,KINDS]]]):SPEC"),
    ("perturbed(1.5):greedy", PerturbationError, "epsilon=1.5 must be a probability"),
    ("perturbed(0.1,flop):greedy", PerturbationError, "unknown mode 'flop'"),
    ("perturbed(0.1,flip,trains):greedy", PerturbationError, "unknown layers 'trains'"),
    ("perturbed(0.1,flip,both,late):greedy", PerturbationError, "unknown kind(s) ['late']"),
    ("perturbed(0.1):dla", PerturbationError, "needs a decision-level base controller"),
    ("perturbed(0.1):nope", UnknownNameError, "unknown controller 'nope'"),
])
def test_bad_specs_raise_specific_errors(spec, error, needle):
    with pytest.raises(error) as info:
        make_controller(spec)
    assert needle in str(info.value)


def test_by_kind_rows_only_at_the_epsilons_asked():
    from sb3_flatland.analysis.robustness import robustness_specs

    specs = robustness_specs(["greedy"], [0, 0.02, 0.05], by_kind=[0.02])
    assert [(s["epsilon"], s["kinds"]) for s in specs] == [
        (0.0, "all"), (0.02, "all"), (0.02, "delay"), (0.02, "go"), (0.02, "deviate"), (0.05, "all")]
    assert len(robustness_specs(["greedy"], [0, 0.02, 0.05], by_kind=True)) == 9


SCRIPT = ROOT / "scripts" / "expert_robustness.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_script_writes_the_table_by_kind_and_resumes(tmp_path):
    out = tmp_path / "rob"
    args = ("--controller", "greedy", "--levels", "0", "--epsilons", "0", "0.3", "--seeds", "2", "--by-kind", "--out", str(out),
            "--no-progress")
    res = run(*args)
    assert res.returncode == 0, res.stderr[-2000:]
    records = read_records(out.with_suffix(".csv"))
    specs = {r["controller"] for r in records}
    assert specs == {"greedy", "perturbed(0.3,flip,both):greedy", *(f"perturbed(0.3,flip,both,{k}):greedy" for k in ("delay", "go", "deviate"))}
    assert len(records) == 10
    md = out.with_suffix(".md").read_text()
    assert "| greedy | all | 0 | 0 | 2 |" in md and "| greedy | deviate | 0 | 0.3 | 2 |" in md and "git revision" in md
    assert out.with_suffix(".png").stat().st_size > 10_000
    res = run(*args)  # a rerun finds every episode recorded
    assert res.returncode == 0 and len(read_records(out.with_suffix(".csv"))) == 10


@pytest.mark.parametrize("args, needle", [
    (["--controller", "greedy", "--epsilons", "2"], "epsilon 2.0 must be a probability in [0, 1]"),
    (["--controller", "greedy", "--mode", "flop"], "unknown mode 'flop'"),
    (["--controller", "greedy", "--layers", "trains"], "unknown layers 'trains'"),
    (["--controller", "dla"], "needs a decision-level base controller"),
    (["--controller", "greedy", "--levels", "9"], "unknown level 9"),
])
def test_script_bad_input_is_one_line_exit_2(args, needle, tmp_path):
    res = run(*args, "--out", str(tmp_path / "x"))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and needle in lines[0], res.stderr
