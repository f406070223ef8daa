"""The dispatch guard (sb3_flatland.controllers.guarded) on a hand-made single track, and the maze controller."""

from __future__ import annotations

import numpy as np
import pytest
from rails import E, W, Train, build_env, single_track

from sb3_flatland.controllers import GreedyDispatcher, HierarchicalController, GreedyRouter
from sb3_flatland.registry import make_controller
from sb3_flatland.controllers.base import Controller
from sb3_flatland.controllers.guarded import GuardedDispatcher
from sb3_flatland.errors import UnknownNameError
from sb3_flatland.evaluation import run_episode
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction
from sb3_flatland.sim.simulator import Simulator

# A leaves eastwards at step 1; B is ready at step 3 at the far end, heading west: head-on on one track.
HEAD_ON = [
    Train(start=(0, 1), heading=E, target=(0, 8), earliest_departure=1, latest_arrival=30),
    Train(start=(0, 8), heading=W, target=(0, 1), earliest_departure=3, latest_arrival=30),
]


class Recorder(Controller):
    """A dispatcher that dispatches whatever its mask allows and remembers the masks it was shown."""

    kinds = frozenset({DecisionKind.DISPATCH})

    def __init__(self) -> None:
        self.masks: list[tuple[int, int, list]] = []

    def act(self, sim, decisions):
        self.masks.extend((sim.elapsed_steps, d.handle, d.mask.tolist()) for d in decisions)
        return {d.handle: int(DispatchAction.DISPATCH) if d.mask[0] else int(DispatchAction.WAIT) for d in decisions}


def play(dispatcher, trains=HEAD_ON):
    sim = Simulator(build_env(single_track(10), trains, 40))
    return sim, run_episode(HierarchicalController(dispatcher, GreedyRouter()), sim)


def test_greedy_within_the_guard_waits_for_the_oncoming_train_like_conflict_aware():
    _, greedy = play(GreedyDispatcher())
    assert greedy.n_deadlocked == 2  # the unguarded dispatcher sends B head-on into A
    sim, guarded = play(GuardedDispatcher(GreedyDispatcher()))
    assert guarded.n_arrived == 2 and guarded.n_deadlocked == 0
    aware_sim, _ = play(make_controller("conflict_aware").dispatcher)
    np.testing.assert_array_equal(sim.departure_step, aware_sim.departure_step)  # the same departures as the rule


def test_the_inner_dispatcher_sees_dispatch_masked_while_the_rule_holds_the_train():
    inner = Recorder()
    sim, m = play(GuardedDispatcher(inner))
    assert m.n_arrived == 2
    b_masks = [(t, mask) for t, h, mask in inner.masks if h == 1]
    held = [t for t, mask in b_masks if mask == [False, True]]
    free = [t for t, mask in b_masks if mask == [True, True]]
    assert held and free and max(held) < min(free)  # held while A is on the track, then free to go
    assert sim.departure_step[1] == min(free) + 1


def test_trains_dispatched_in_the_same_timestep_count_as_active():
    # Both ends ready at step 1: the rule lets A (handle 0) go and holds B back in the same timestep.
    both = [Train((0, 1), E, (0, 8), earliest_departure=1, latest_arrival=30),
            Train((0, 8), W, (0, 1), earliest_departure=1, latest_arrival=30)]
    sim, m = play(GuardedDispatcher(GreedyDispatcher()), both)
    assert m.n_deadlocked == 0 and m.n_arrived == 2
    assert sim.departure_step[0] < sim.departure_step[1]


def test_guarded_specs_and_errors():
    c = make_controller("guarded:greedy+greedy")
    assert isinstance(c.dispatcher, GuardedDispatcher) and isinstance(c.dispatcher.inner, GreedyDispatcher)
    assert c.dispatcher.name == "guarded:greedy_dispatch"
    with pytest.raises(UnknownNameError, match="only a dispatcher can be guarded"):
        make_controller("greedy+guarded:greedy")
    with pytest.raises(TypeError, match="cannot answer dispatch"):
        GuardedDispatcher(GreedyRouter())


def test_maze_runs_a_guard_trained_dispatcher_within_the_guard(tmp_path):
    from sb3_flatland.controllers.guarded import DISPATCH_GUARD_ATTR
    from sb3_flatland.controllers.maze_paper import maze_paper_controller
    from sb3_flatland.training.bc import new_model, save_model

    tiny = {"features_extractor": "mads", "features_extractor_kwargs": {"embed_dim": 8, "net_arch": [8]}, "net_arch": [8]}
    plain = new_model("dispatch", "MultiInputPolicy", tiny)
    save_model(plain, tmp_path / "plain.zip")
    setattr(plain, DISPATCH_GUARD_ATTR, True)
    save_model(plain, tmp_path / "guarded.zip")
    router = save_model(new_model("routing", "MlpPolicy", {"net_arch": [8]}), tmp_path / "routing.zip")
    assert not isinstance(maze_paper_controller(tmp_path / "plain.zip", router).dispatcher, GuardedDispatcher)
    assert isinstance(maze_paper_controller(tmp_path / "guarded.zip", router).dispatcher, GuardedDispatcher)
