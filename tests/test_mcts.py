"""MCTS over one train's decisions (sb3_flatland.controllers.mcts_planner) on the hand-made passing loop."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import rails
import torch
from rails import E, W, Train, build_env

from sb3_flatland.controllers import HierarchicalController, GreedyDispatcher
from sb3_flatland.registry import make_controller
from sb3_flatland.controllers.policy import PolicyController
from sb3_flatland.evaluation import run_episode
from sb3_flatland.sim.decisions import DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.controllers.mcts_planner import MCTSConfig, MCTSConfigError, MCTSPlanner
from sb3_flatland.sim.options import SimOptions

# Train 0 heads east for (1, 7), train 1 west for (1, 0): both reach the passing loop's switches at step 3.
TRAINS = [Train((1, 1), E, (1, 7), latest_arrival=30), Train((1, 6), W, (1, 0), earliest_departure=1, latest_arrival=30)]


PEAK, LEAN = 10.0, 2.0


@pytest.fixture(scope="module")
def learned(tmp_path_factory) -> str:
    """Spec of a small learned MADS (within the dispatch guard, as ``maze``) + MAPF pair, freshly initialised: the
    search tests need a learned policy, not the shipped one."""
    from sb3_flatland.training.bc import new_model, save_model

    d = tmp_path_factory.mktemp("learned")
    dispatch = new_model("dispatch", "MultiInputPolicy", {"features_extractor": "mads",
                         "features_extractor_kwargs": {"embed_dim": 8, "net_arch": [8]}, "net_arch": [8]}, seed=1)
    routing = new_model("routing", "MlpPolicy", {"net_arch": [8]}, seed=2, mapf_layout="look_through")
    for model in (dispatch, routing):
        # Peaked priors leaning to the first action (Dispatch, Planned), as a trained policy's: a fresh one is near
        # uniform, so it stops at random and is searched at every decision.
        with torch.no_grad():
            model.policy.action_net.weight.mul_(PEAK)
            model.policy.action_net.bias[0] += LEAN
    return f"guarded:{save_model(dispatch, d / 'dispatch.zip')}+{save_model(routing, d / 'routing.zip')}"


def at_the_switches() -> Simulator:
    sim = Simulator(build_env(rails.passing_loop(), TRAINS, 40), options=SimOptions("decision_points"))
    sim.step({d.handle: 0 for d in sim.pending})  # dispatch both
    assert sorted((d.handle, d.kind) for d in sim.pending) == [(0, DecisionKind.ROUTING), (1, DecisionKind.ROUTING)]
    return sim


def test_search_avoids_the_head_on_deadlock_its_prior_policy_walks_into():
    sim = at_the_switches()
    greedy = make_controller("greedy")
    snap = sim.snapshot()
    assert run_episode(greedy, sim).n_deadlocked == 2  # both on the main line: head-on
    sim.restore(snap)
    (decision,) = [d for d in sim.pending if d.handle == 0]
    result = MCTSPlanner(greedy, MCTSConfig(n_simulations=12, depth=20)).search(sim, decision)
    assert result.action == RoutingAction.DEVIATE  # the siding lets the other train pass
    assert result.q[RoutingAction.DEVIATE] > result.q[RoutingAction.PLANNED]
    assert result.visits.sum() == 12


def test_the_simulator_is_left_exactly_as_it_was():
    sim = at_the_switches()
    before = pickle.dumps(sim.snapshot())
    pending = [(d.handle, d.kind, d.mask.tolist()) for d in sim.pending]
    (decision,) = [d for d in sim.pending if d.handle == 0]
    MCTSPlanner(make_controller("greedy"), MCTSConfig(n_simulations=8, depth=15)).search(sim, decision)
    assert pickle.dumps(sim.snapshot()) == before
    assert [(d.handle, d.kind, d.mask.tolist()) for d in sim.pending] == pending


def test_visit_counts_follow_the_priors_when_all_returns_are_equal():
    from sb3_flatland.training.bc import new_model

    model = new_model("routing", "MlpPolicy", {"net_arch": [4]}, decision_set="decision_points")
    with torch.no_grad():  # a prior of about [0.6, 0.1, 0.3] whatever the observation
        for p in model.policy.action_net.parameters():
            p.zero_()
        model.policy.action_net.bias.copy_(torch.log(torch.tensor([0.6, 0.1, 0.3])))
    router = PolicyController(model)
    policy = HierarchicalController(GreedyDispatcher(), router)
    sim = at_the_switches()
    (decision,) = [d for d in sim.pending if d.handle == 0]
    np.testing.assert_allclose(router.probabilities(sim, [decision])[0], [0.6, 0.1, 0.3], atol=1e-6)
    zero = {"flatland": 0, "arrival": 0, "deadlock": 0}
    result = MCTSPlanner(policy, MCTSConfig(n_simulations=200, depth=1), reward=zero).search(sim, decision)
    np.testing.assert_allclose(result.visits / 200, [0.6, 0.1, 0.3], atol=0.03)
    assert not result.q.any()


class _Hold(GreedyDispatcher):
    """Holds every train: a heuristic base whose answer is not action 0."""

    def act(self, sim, decisions):
        return {d.handle: int(DispatchAction.WAIT) for d in decisions}


def test_a_search_that_sees_no_difference_keeps_the_policy_s_answer():
    sim = Simulator(build_env(rails.passing_loop(), TRAINS, 40), options=SimOptions("decision_points"))
    (decision,) = [d for d in sim.pending if d.handle == 0]
    assert decision.kind == DecisionKind.DISPATCH and decision.mask.all()
    zero = {"flatland": 0, "arrival": 0, "deadlock": 0}
    policy = HierarchicalController(_Hold(), make_controller("greedy").router)
    result = MCTSPlanner(policy, MCTSConfig(n_simulations=2, depth=1), reward=zero).search(sim, decision)
    assert result.visits.tolist() == [1, 1] and not result.q.any()  # uniform priors, equal returns
    assert result.action == DispatchAction.WAIT  # the policy's answer, not action 0 (Dispatch)
    greedy = MCTSPlanner(make_controller("greedy"), MCTSConfig(n_simulations=2, depth=1), reward=zero)
    assert greedy.search(sim, decision).action == DispatchAction.DISPATCH


def test_bad_settings_and_a_decision_that_is_not_pending():
    for bad, match in (({"n_simulations": 0}, "n_simulations"), ({"depth": 0}, "depth"), ({"c_puct": 0}, "c_puct")):
        with pytest.raises(MCTSConfigError, match=match):
            MCTSConfig(**bad)
    sim = at_the_switches()
    (decision,) = [d for d in sim.pending if d.handle == 0]
    sim.step({d.handle: 0 for d in sim.pending})
    with pytest.raises(ValueError, match="not pending"):
        MCTSPlanner(make_controller("greedy")).search(sim, decision)


def test_mcts_online_as_a_controller_and_its_spec_errors(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from sb3_flatland.controllers.mcts import MCTSController

    sim = at_the_switches()
    controller = make_controller("mcts(12,20):greedy")
    assert isinstance(controller, MCTSController) and controller.name == "mcts(12,20):greedy"
    m = run_episode(controller, sim)
    assert m.n_arrived == 2 and m.n_deadlocked == 0  # greedy alone deadlocks both trains here
    assert make_controller("mcts:greedy").planner.config.n_simulations == 16
    with pytest.raises(MCTSConfigError, match="n_simulations"):
        make_controller("mcts(0,5):greedy")
    with pytest.raises(TypeError, match="Flatland actions"):
        make_controller("mcts:pp")
    root = Path(__file__).resolve().parent.parent
    res = subprocess.run([sys.executable, str(root / "scripts" / "evaluate.py"), "--controller", "mcts(4,-1):greedy",
                          "--out", str(tmp_path / "x"), "--no-progress"], capture_output=True, text=True, cwd=root)
    assert res.returncode == 2 and "depth=-1" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_mcts_as_the_expert_of_a_collection():
    from sb3_flatland.levels import get_level
    from sb3_flatland.training.trajectories import EpisodeTask, collect_episode

    arrays, meta = collect_episode(EpisodeTask(level=get_level(0), seed=1, expert="mcts(2,3):greedy", record=("routing",)))
    assert meta["expert"] == "mcts(2,3):greedy" and len(arrays["routing__expert_action"]) > 0
    np.testing.assert_array_equal(arrays["routing__action"], arrays["routing__expert_action"])  # the expert drove


def constant_router(probs, decision_set="decision_points") -> PolicyController:
    """A routing policy whose probabilities are ``probs`` whatever it observes."""
    from sb3_flatland.training.bc import new_model

    model = new_model("routing", "MlpPolicy", {"net_arch": [4]}, decision_set=decision_set)
    with torch.no_grad():
        for p in model.policy.action_net.parameters():
            p.zero_()
        model.policy.action_net.bias.copy_(torch.log(torch.tensor(probs)))
    return PolicyController(model)


def test_a_confident_prior_is_not_searched():
    from sb3_flatland.controllers.mcts import MCTSController

    policy = HierarchicalController(GreedyDispatcher(), constant_router([0.6, 0.1, 0.3]))
    for confident, searched in ((0.5, 0), (0.7, 1)):
        sim = at_the_switches()
        (decision,) = [d for d in sim.pending if d.handle == 0]
        controller = MCTSController(policy, n_simulations=4, depth=5, confident=confident)
        controller.reset(sim)
        answer = controller.act(sim, [decision])
        assert (controller.searches, controller.skipped) == (searched, 1 - searched)
        if not searched:
            assert answer == {0: int(RoutingAction.PLANNED)}  # the prior's top action
    with pytest.raises(MCTSConfigError, match="CONFIDENT"):
        make_controller("mcts(4,5,1.5):greedy")
    with pytest.raises(MCTSConfigError, match="confident"):
        MCTSController(policy, confident=0.0)


def test_a_search_over_a_guarded_dispatcher_never_dispatches_a_train_the_guard_holds():
    from rails import single_track

    from sb3_flatland.controllers.mcts import MCTSController
    from sb3_flatland.sim.decisions import DispatchAction
    from test_guarded import HEAD_ON

    sim = Simulator(build_env(single_track(10), HEAD_ON, 40))
    controller = MCTSController(make_controller("guarded:greedy+greedy"), n_simulations=4, depth=10)
    searched, search = [], controller.planner.search

    def recording_search(sim, decision, fixed=None, **kwargs):
        searched.append((sim.elapsed_steps, decision.handle, decision.mask.tolist()))
        return search(sim, decision, fixed, **kwargs)

    controller.planner.search = recording_search
    m = run_episode(controller, sim)
    guarded_sim = Simulator(build_env(single_track(10), HEAD_ON, 40))
    run_episode(make_controller("guarded:greedy+greedy"), guarded_sim)
    assert m.n_deadlocked == 0 and m.n_arrived == 2
    # B leaves no earlier than the guard lets it, and while the guard holds it only Wait is allowed: nothing to
    # search (unguarded, Dispatch would be searched from B's first decision on).
    assert sim.departure_step[1] >= guarded_sim.departure_step[1] > HEAD_ON[1].earliest_departure
    b = [(t, mask) for t, h, mask in searched if h == 1]
    assert all(mask == [True, True] and t >= guarded_sim.departure_step[1] - 1 for t, mask in b)


def test_a_prior_trained_under_another_decision_set_is_refused(learned):
    from sb3_flatland.controllers.mcts import MCTSController
    from sb3_flatland.errors import PartnerModelError

    policy = HierarchicalController(GreedyDispatcher(), constant_router([0.6, 0.1, 0.3], decision_set="signals"))
    sim = at_the_switches()  # decision_points
    with pytest.raises(PartnerModelError, match="decision set 'signals'"):
        MCTSController(policy).reset(sim)
    with pytest.raises(PartnerModelError, match="dispatch view"):
        dispatch_model = learned.split(":", 1)[1].split("+")[0]
        make_controller(f"mcts:{dispatch_model}")  # a dispatch model is no monolithic controller


def _searched_decisions(sim: Simulator, policy, n: int) -> list:
    """(sim snapshot, decision) of the first ``n`` decisions with a choice of ``policy``'s own episode."""
    out = []
    while not sim.done and len(out) < n:
        pending = sim.pending
        out += [(sim.snapshot(), d) for d in pending if d.mask.sum() > 1 and sim.elapsed_steps > 5][: n - len(out)]
        sim.step(policy.act(sim, pending))
    return out


@pytest.mark.parametrize("spec", ["learned", "conflict_aware"])
def test_replaying_repeated_timesteps_gives_the_same_search(spec, learned):
    """Reuse (the default) against simulating every timestep, on level-2 decisions of both layers: the same actions,
    visits, returns and timesteps, the simulator left as found; and a policy that is not stateless is never replayed."""
    policy = make_controller(learned if spec == "learned" else spec)
    assert policy.stateless
    sim = Simulator.from_level(2, 3)
    policy.reset(sim)
    reuse, every = MCTSPlanner(policy, MCTSConfig(12, 15)), MCTSPlanner(policy, MCTSConfig(12, 15, reuse=False))
    kinds = set()
    for snap, d in _searched_decisions(sim, policy, 6):
        sim.restore(snap)
        a, b = reuse.search(sim, d), every.search(sim, d)
        assert (a.action, a.visits.tolist(), a.q.tolist(), a.timesteps) == (b.action, b.visits.tolist(), b.q.tolist(), b.timesteps)
        assert pickle.dumps(sim.snapshot()) == pickle.dumps(snap)
        kinds.add(d.kind)
    assert kinds == {DecisionKind.DISPATCH, DecisionKind.ROUTING} or spec == "conflict_aware"


def test_only_stateless_policies_are_replayed(learned):
    assert make_controller("greedy").stateless and make_controller(learned).stateless
    assert not make_controller("random").stateless and not make_controller("pp_decisions").stateless
    sampling = PolicyController(make_controller(learned).router.model, deterministic=False)
    assert not sampling.stateless
    assert not HierarchicalController(GreedyDispatcher(), sampling).stateless
    sim = at_the_switches()
    (decision,) = [d for d in sim.pending if d.handle == 0]
    planner = MCTSPlanner(make_controller("random"), MCTSConfig(n_simulations=4, depth=10))
    planner.search(sim, decision)
    assert planner._reuse is False


def test_mcts_online_shares_the_searches_of_one_timestep_and_plays_the_same_episode(learned):
    """MCTS online replays within and across the searches of a timestep; simulating every timestep instead plays the
    same episode (level 2 has timesteps with several trains searched)."""
    from sb3_flatland.controllers.mcts import MCTSController

    def play(reuse: bool):
        controller = MCTSController(make_controller(learned), n_simulations=2, depth=5, confident=0.9)
        controller.planner = MCTSPlanner(controller.base, MCTSConfig(2, 5, reuse=reuse))
        sim = Simulator.from_level(2, 4)
        controller.reset(sim)
        answers, several = [], 0
        while not sim.done and sim.elapsed_steps < 40:
            before = controller.searches
            a = controller.act(sim, sim.pending)
            several += controller.searches - before > 1
            answers.append(sorted(a.items()))
            sim.step(a)
        return answers, several, controller.searches

    shared, several, n = play(True)
    assert several > 0 and n > 5
    assert play(False) == (shared, several, n)
