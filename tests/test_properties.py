"""Properties on small random rails from Flatland's own generators (sparse rail and line generators, through
:class:`sb3_flatland.levels.Level`), with random allowed answers: under the shield no train ever deadlocks; every
train ends in exactly one of arrived, cancelled, stuck on the map or deadlocked, as Flatland's own train states say;
and snapshot / restore returns the same future, malfunctions and the shield included.

Hypothesis draws the rails (size, trains, cities, speeds, malfunctions, seed) and the answers' seed; ``derandomize``
makes every run draw the same examples (no example database), and the example counts keep the file under a minute.
"""

from __future__ import annotations

import warnings

import numpy as np
from flatland.envs.step_utils.states import TrainState
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from sb3_flatland.controllers import RandomController
from sb3_flatland.evaluation import run_episode
from sb3_flatland.levels import Level, make_env
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

SETTINGS = dict(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: Small instances of the sparse generator: 2-6 trains on 22-28 x 22-28 cells (it cannot fit two cities on 20 x 20),
#: 2 cities, malfunctions often or never.
levels = st.builds(
    Level,
    n_trains=st.integers(2, 6),
    width=st.integers(22, 28),
    height=st.integers(22, 28),
    n_cities=st.just(2),
    malfunction_interval=st.sampled_from([0, 40]),
    malfunction_duration=st.just((3, 8)),
    max_rails_between_cities=st.integers(1, 2),
    max_rail_pairs_in_city=st.integers(1, 2),
    speed_profile=st.sampled_from(["constant", "fractional"]),
)


def simulator(level: Level, seed: int, shield: bool) -> Simulator:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the sparse generator warns when it places fewer cities than asked
        try:
            env = make_env(level, seed)
        except Exception as exc:  # a draw the generator cannot build is not an example
            if "Cannot fit" not in str(exc):
                raise
            reject()
        return Simulator(env, options=SimOptions(shield=shield))


@settings(max_examples=12, **SETTINGS)
@given(level=levels, seed=st.integers(0, 10_000), answers=st.integers(0, 2**31 - 1))
def test_random_answers_under_the_shield_never_deadlock(level, seed, answers):
    m = run_episode(RandomController(seed=answers), simulator(level, seed, shield=True))
    assert m.n_deadlocked == 0


@settings(max_examples=12, **SETTINGS)
@given(level=levels, seed=st.integers(0, 10_000), answers=st.integers(0, 2**31 - 1), shield=st.booleans())
def test_every_train_ends_in_exactly_one_outcome_as_flatland_says(level, seed, answers, shield):
    sim = simulator(level, seed, shield)
    m = run_episode(RandomController(seed=answers), sim)
    states = [a.state_machine.state for a in sim.env.agents]
    arrived = [s == TrainState.DONE for s in states]
    off_map = [s in (TrainState.WAITING, TrainState.READY_TO_DEPART, TrainState.MALFUNCTION_OFF_MAP) for s in states]
    dead = (sim.deadlock_step >= 0).tolist()
    assert m.n_trains == level.n_trains == len(states)
    assert m.n_arrived == sum(arrived) == sum(a.arrival_time is not None for a in sim.env.agents)
    assert m.n_cancelled == sum(off_map) == int((sim.departure_step < 0).sum())
    assert m.n_deadlocked == sum(d and not a for d, a in zip(dead, arrived))
    assert m.n_in_transit == sum(not (a or o or d) for a, o, d in zip(arrived, off_map, dead))
    assert m.n_arrived + m.n_cancelled + m.n_in_transit + m.n_deadlocked == m.n_trains
    assert m.success_rate == m.n_arrived / m.n_trains and m.deadlock_rate == m.n_deadlocked / m.n_trains
    assert m.elapsed_steps <= m.max_episode_steps == sim.env._max_episode_steps
    if shield:
        assert m.n_deadlocked == 0


def _future(sim: Simulator, answers: list[dict[int, int]] | None, rng: np.random.Generator) -> tuple[list, object]:
    """Play to the end: the given answers in order (None: random allowed ones); return every timestep's state and
    answers, and the metrics."""
    log, i = [], 0
    while not sim.done:
        pending = [(d.handle, d.kind.name, d.mask.tolist()) for d in sim.pending]
        if answers is None:
            act = {d.handle: int(rng.choice(np.flatnonzero(d.mask))) for d in sim.pending}
        else:
            act, i = answers[i], i + 1
        log.append((sim.elapsed_steps, sim.positions.tolist(), sim.train_states.tolist(),
                    sim.malfunction_remaining().tolist(), pending, act))
        sim.step(act)
    return log, sim.metrics()


@settings(max_examples=10, **SETTINGS)
@given(level=levels, seed=st.integers(0, 10_000), answers=st.integers(0, 2**31 - 1), shield=st.booleans(),
       at=st.floats(0.0, 0.9))
def test_snapshot_restore_returns_the_same_future(level, seed, answers, shield, at):
    # Play the episode once to learn its length, then again to a point a fraction `at` into its decisions, snapshot,
    # play on, restore, and play the same answers again: the same states, decisions, malfunctions and metrics.
    rng = np.random.default_rng(answers)
    first, _ = _future(simulator(level, seed, shield), None, rng)
    sim = simulator(level, seed, shield)
    k = int(at * len(first))
    for *_, act in first[:k]:
        sim.step(act)
    snap = sim.snapshot()
    rng = np.random.default_rng(answers + 1)
    ahead, m1 = _future(sim, None, rng)
    sim.restore(snap)
    again, m2 = _future(sim, [act for *_, act in ahead], rng)
    assert again == ahead and m2 == m1
    assert m1.n_trains == level.n_trains
