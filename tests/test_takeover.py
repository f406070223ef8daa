"""Take-overs (sb3_flatland.evaluation.takeover_episodes, scripts/takeover.py): FIRST drives until a fraction of T_max,
then each THEN is reset on the live simulator in the state FIRST left and plays to the end."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import pytest

from sb3_flatland.controllers import Controller
from sb3_flatland.errors import TakeoverError, UnknownNameError
from sb3_flatland.evaluation import (
    check_fraction, evaluate_episode, hand_over, read_records, split_controller_name, split_takeover_spec, take_over,
    evaluate_takeovers, takeover_episodes, takeover_spec, takeover_step,
)
from sb3_flatland.levels import make_env
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.decisions import Decision
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

sys.path.insert(0, os.path.dirname(__file__))
from rails import DEAD_END_EAST, DEAD_END_WEST, EMPTY, HORIZONTAL, E, N, S, Train, W, build_env, cell  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "takeover.py"
SHIELD = SimOptions(shield=True)


class Recording(Controller):
    """Answers like ``inner`` and records what it saw: the state at each reset, the timesteps it answered at."""

    def __init__(self, inner: str) -> None:
        self.inner = make_controller(inner)
        self.name = f"recording_{inner}"
        self.resets: list[dict] = []
        self.acted_at: list[int] = []

    def reset(self, sim: Simulator) -> None:
        self.resets.append({"elapsed": sim.elapsed_steps, "positions": sim.positions, "states": sim.train_states,
                            "pending": [(d.handle, d.kind, tuple(d.mask.tolist())) for d in sim.pending]})
        self.inner.reset(sim)

    def act(self, sim: Simulator, decisions: Sequence[Decision]) -> dict[int, int]:
        self.acted_at.append(sim.elapsed_steps)
        return self.inner.act(sim, decisions)


def _first_alone(spec: str, level: int, seed: int, fraction: float, options: SimOptions = SHIELD) -> Simulator:
    """The simulator as FIRST leaves it, played by hand: what the take-over must hand to THEN."""
    sim = Simulator.from_level(level, seed, options=options)
    first = make_controller(spec)
    first.reset(sim)
    step = takeover_step(fraction, sim.max_episode_steps)
    while not sim.done and sim.elapsed_steps < step:
        sim.step(first.act(sim, sim.pending))
    return sim


# ------------------------------------------------------------------------------------------------ names and steps
def test_names_round_trip_and_the_hand_over_step_is_exact():
    assert takeover_spec("greedy", 0.1, "pp_decisions") == "greedy>10%>pp_decisions"
    assert takeover_spec("greedy", 0.125, "conflict_aware") == "greedy>12.5%>conflict_aware"
    assert split_takeover_spec("greedy>12.5%>conflict_aware") == ("greedy", 0.125, "conflict_aware")
    assert split_takeover_spec("greedy") is None and split_takeover_spec("conflict_aware+greedy") is None
    assert split_controller_name("greedy>10%>pp_decisions@shield") == ("greedy>10%>pp_decisions", SHIELD)
    assert takeover_step(0.1, 100) == 10  # 0.1 * 100 is 10.000000000000002 in floating point
    assert takeover_step(0.25, 141) == 36 and takeover_step(0.01, 20) == 1


@pytest.mark.parametrize("fraction", [0, 1, -0.1, 1.5, math.nan, "x"])
def test_a_fraction_outside_the_open_unit_interval_is_refused(fraction):
    with pytest.raises(TakeoverError, match="fraction"):
        check_fraction(fraction)
    with pytest.raises(TakeoverError, match="fraction"):
        takeover_episodes("greedy", fraction, ["greedy"], 0, 0)


def test_unknown_specs_and_flatland_level_controllers_are_refused(tmp_path):
    with pytest.raises(UnknownNameError, match="nope"):
        takeover_episodes("greedy", 0.1, ["nope"], 0, 0)
    with pytest.raises(UnknownNameError, match="nope"):
        evaluate_takeovers("nope", [0.1], ["greedy"], [0], [0], tmp_path / "r.csv", progress=False)
    # Flatland-level controllers act every timestep on Flatland actions: they can take no part, on either side.
    for first, then in [("dla", "greedy"), ("greedy", "dla"), ("pp", "greedy"), ("greedy", "pp")]:
        bad = first if first != "greedy" else then
        with pytest.raises(TakeoverError, match=f"{bad} acts on Flatland actions"):
            takeover_episodes(first, 0.1, [then], 0, 0)
    with pytest.raises(TakeoverError, match="at least one THEN"):
        evaluate_takeovers("greedy", [0.1], [], [0], [0], tmp_path / "r.csv", progress=False)
    assert not (tmp_path / "r.csv").exists()  # refused before anything was written


# --------------------------------------------------------------------------------------------- the hand-over
@pytest.mark.parametrize("fraction", [0.1, 0.25])
def test_then_starts_from_the_state_first_left_and_is_reset_mid_episode(fraction):
    level, seed = 2, 3
    alone = _first_alone("greedy", level, seed, fraction)
    first, thens = Recording("greedy"), [Recording("pp_decisions"), Recording("conflict_aware")]
    takeover_episodes(first, fraction, thens, level, seed, SHIELD)
    step = takeover_step(fraction, alone.max_episode_steps)
    (fresh,) = first.resets
    assert (fresh["positions"] < 0).all() and fresh["elapsed"] < step  # FIRST starts the episode: nobody departed yet
    assert max(first.acted_at) < step  # and answers nothing after the hand-over
    for then in thens:
        (seen,) = then.resets  # reset once, mid-episode
        assert step <= seen["elapsed"] == alone.elapsed_steps < alone.max_episode_steps
        assert (seen["positions"] == alone.positions).all() and (seen["states"] == alone.train_states).all()
        assert seen["pending"] == [(d.handle, d.kind, tuple(d.mask.tolist())) for d in alone.pending]
        assert (seen["positions"] >= 0).any()  # trains stand on the map: a state THEN did not make
        assert min(then.acted_at) == seen["elapsed"]


def test_every_then_gets_the_same_state_and_replays_alone():
    level, seed, fraction = 1, 4, 0.25
    both = takeover_episodes("greedy", fraction, ["pp_decisions", "conflict_aware", "greedy"], level, seed, SHIELD)
    reversed_ = takeover_episodes("greedy", fraction, ["greedy", "conflict_aware", "pp_decisions"], level, seed, SHIELD)
    assert [r.controller for r in both] == [f"greedy>25%>{t}@shield" for t in ("pp_decisions", "conflict_aware", "greedy")]
    assert {r.controller: r.metrics for r in both} == {r.controller: r.metrics for r in reversed_}
    for r in both:  # a record names its episode: the evaluator replays it alone (results/ records are re-played so)
        spec, options = split_controller_name(r.controller)
        assert evaluate_episode(spec, level, seed, options).metrics == r.metrics
    # Greedy answers from the state alone, so greedy taking over from greedy is greedy's own episode.
    assert both[2].metrics == evaluate_episode("greedy", level, seed, SHIELD).metrics


def test_what_a_then_told_the_shield_is_forgotten_before_the_next():
    # pp_decisions_told tells the shield its movers and binds its branches; greedy after it in the same run must
    # play as greedy alone does (on this episode it did not, while the told planner's movers stayed with the shield).
    level, seed = 3, 0
    after = takeover_episodes("greedy", 0.25, ["pp_decisions_told", "greedy"], level, seed, SHIELD)
    alone = takeover_episodes("greedy", 0.25, ["greedy", "pp_decisions_told"], level, seed, SHIELD)
    assert {r.controller: r.metrics for r in after} == {r.controller: r.metrics for r in alone}
    assert after[1].metrics == evaluate_episode("greedy", level, seed, SHIELD).metrics


def test_an_episode_over_before_the_hand_over_is_first_s():
    # Two trains that arrive long before half of T_max: at the hand-over there is nothing left to decide.
    env = build_env(_loop_rail(), [Train((1, 3), E, (1, 12)), Train((1, 2), E, (1, 11))], 60)
    sim = Simulator(env)
    then = Recording("pp_decisions")
    handed = hand_over(make_controller("greedy"), sim, 0.5)
    assert sim.done
    assert take_over(then, sim, handed).success_rate == 1.0 and then.resets == []


# --------------------------------------------------------------------------------------------- records
def test_records_append_and_resume(tmp_path):
    out = tmp_path / "takeover.csv"
    rows = evaluate_takeovers("greedy", [0.1], ["conflict_aware"], [0], [0, 1], out, progress=False, options=SHIELD)
    assert sorted((r["controller"], r["level"], r["seed"]) for r in rows) == [
        ("greedy>10%>conflict_aware@shield", "0", 0), ("greedy>10%>conflict_aware@shield", "0", 1)]
    assert all(r["git_rev"] for r in rows)
    again = evaluate_takeovers("greedy", [0.1], ["conflict_aware"], [0], [0, 1], out, progress=False, options=SHIELD)
    assert again == rows  # nothing re-run
    more = evaluate_takeovers("greedy", [0.1, 0.25], ["conflict_aware", "greedy"], [0], [0, 1], out, progress=False,
                              options=SHIELD)
    assert len(more) == 8 and more[:2] == rows  # only the missing (fraction, THEN, seed) triples were appended
    assert len({(r["controller"], r["seed"]) for r in more}) == 8


def test_records_of_workers_equal_records_in_process(tmp_path):
    args = ("greedy", [0.25], ["pp_decisions", "greedy"], [0], [2, 3])
    serial = evaluate_takeovers(*args, tmp_path / "a.csv", progress=False, options=SHIELD)
    parallel = evaluate_takeovers(*args, tmp_path / "b.csv", workers=2, progress=False, options=SHIELD)
    strip = lambda rows: sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in rows),
                                key=lambda r: (r["controller"], r["seed"]))
    assert strip(serial) == strip(parallel)


# --------------------------------------------------------------------------------------------- the command
def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_the_command_writes_records_table_and_figure(tmp_path):
    out = tmp_path / "tk"
    res = run("--first", "greedy", "--at", "0.25", "--then", "pp_decisions", "greedy", "--levels", "0", "--seeds", "2",
              "--shield", "--out", str(out), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert "| 0 | greedy>25%>pp_decisions@shield | 2 |" in res.stdout
    md = out.with_suffix(".md").read_text()
    assert "git revision" in md and "scripts/takeover.py --first greedy --at 0.25 --then pp_decisions greedy" in md
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert len(read_records(out.with_suffix(".csv"))) == 4


@pytest.mark.parametrize("args, needle", [
    (["--at", "0"], "must lie strictly between 0 and 1"),
    (["--at", "1.2"], "must lie strictly between 0 and 1"),
    (["--at", "x"], "invalid float value"),
    (["--then", "nope"], "unknown controller 'nope'"),
    (["--first", "nope"], "unknown controller 'nope'"),
    (["--first", "dla"], "dla acts on Flatland actions"),
    (["--then", "pp"], "pp acts on Flatland actions"),
    (["--levels", "9"], "unknown level 9"),
])
def test_bad_input_is_one_line_exit_2(args, needle, tmp_path, monkeypatch, capsys):
    from sb3_flatland.commands import takeover as command

    monkeypatch.setattr(command, "interrupt_on_termination", lambda: None)  # in-process: leave pytest's signals be
    given = dict(zip(args[::2], args[1::2]))
    options = {"--first": "greedy", "--at": "0.1", "--then": "greedy", **given}
    with pytest.raises(SystemExit) as exit_:
        command.main([x for k, v in options.items() for x in (k, v)] + ["--out", str(tmp_path / "x"), "--no-progress"])
    assert exit_.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines
    assert not (tmp_path / "x.csv").exists()


# --------------------------------------------------------------------------------------------- a hand-made jam
def _loop_rail() -> np.ndarray:
    """A main line of 14 cells (dead ends at both ends) with a passing loop above cells 5-8.

    ::

        col:  0   1   2   3   4   5   6   7   8   9  10  11  12  13
        row 0                     +---+---+---+
                                  |           |
        row 1 |---+---+---+---+---S---+---+---M---+---+---+---+---|

    ``S`` = (1, 5): heading east, straight on the main line or left into the loop; ``M`` = (1, 8): heading west,
    straight or right into the loop. Only there can two trains pass each other.
    """
    e, h = EMPTY, HORIZONTAL
    switch_s = cell((E, E), (E, N), (W, W), (S, W))
    switch_m = cell((W, W), (W, N), (E, E), (S, E))
    corner_sw, corner_se = cell((N, E), (W, S)), cell((E, S), (N, W))
    top = [e] * 5 + [corner_sw, h, h, corner_se] + [e] * 5
    main = [DEAD_END_WEST] + [h] * 4 + [switch_s, h, h, switch_m] + [h] * 4 + [DEAD_END_EAST]
    return np.array([top, main], dtype=np.uint16)


def _jam(b_departs: int) -> list[Train]:
    """Trains 0 and 1 eastbound (1 queued behind 0), train 2 westbound towards them: two of them must pass in the loop."""
    return [Train((1, 3), E, (1, 12), latest_arrival=30), Train((1, 2), E, (1, 11), latest_arrival=30),
            Train((1, 10), W, (1, 1), earliest_departure=b_departs, latest_arrival=30)]


@pytest.mark.parametrize("b_departs, fraction, handed_at", [
    # 0 and 2 on the loop's two switches, facing each other across it; 1 right behind 0.
    (0, 0.1, [((1, 5), E), ((1, 4), E), ((1, 8), W)]),
    # 0 already on the loop's main track, 1 behind it on the switch, 2 on the far switch facing 0.
    (2, 0.15, [((1, 7), E), ((1, 6), E), ((1, 8), W)]),
])
def test_pp_decisions_takes_over_a_jam_on_a_passing_loop_and_delivers_every_train(b_departs, fraction, handed_at):
    """Unshielded greedy drives the three trains into the jam (the shield would have kept train 2 off the map); from
    there today's pp_decisions delivers every train, where greedy taking over delivers none."""
    delivered = {}
    for then in ("pp_decisions", "greedy"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = build_env(_loop_rail(), _jam(b_departs), 40)
        sim = Simulator(env)
        handed = hand_over(make_controller("greedy"), sim, fraction)
        assert [a.current_configuration for a in env.agents] == handed_at
        delivered[then] = take_over(make_controller(then), sim, handed)
    assert delivered["pp_decisions"].success_rate == 1.0 and delivered["pp_decisions"].deadlock_rate == 0.0
    assert delivered["greedy"].success_rate == 0.0  # a jam indeed: the shortest paths run head-on


# ------------------------------------------------------------------------------------------ trains given up
def test_pp_decisions_retry_fits_a_train_its_take_over_plan_gave_up_once_others_have_arrived():
    """Shielded greedy's first quarter of level 2 seed 3 leaves a state from which pp_decisions' plan gives up three of
    the trains still waiting to depart; pp_decisions_retry tries them again after each arrival and delivers one of
    them. Where nothing is given up, the retry changes nothing."""
    base, retry = takeover_episodes("greedy", 0.25, ["pp_decisions", "pp_decisions_retry"], 2, 3, SHIELD)
    assert (base.metrics.n_arrived, base.metrics.n_cancelled) == (14, 3)
    assert (retry.metrics.n_arrived, retry.metrics.n_cancelled) == (15, 2)
    assert retry.controller == "greedy>25%>pp_decisions_retry@shield"
    sim = Simulator(make_env(1, 0), options=SHIELD)
    plain = take_over(make_controller("pp_decisions"), sim)
    retrying = make_controller("pp_decisions_retry")
    assert take_over(retrying, Simulator(make_env(1, 0), options=SHIELD)) == plain
    assert plain.n_cancelled == 0 and retrying.planner.stats.get("retries", 0) == 0
