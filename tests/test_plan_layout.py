"""The MAPF ``plan`` layout: the rescheduler beside a learned router (sb3_flatland.controllers.plan_beside), its row
in the routing observation, the routing view, saved routers and imitation data of that layout.

Hand-made rails (tests/rails.py); times follow Flatland 4.3 at speed 1 (see tests/test_sim.py)."""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np
import pytest

from sb3_flatland.controllers.plan_beside import PlanBeside
from sb3_flatland.controllers.policy import PolicyController
from sb3_flatland.envs.multi_agent import TrainsParallelEnv
from sb3_flatland.envs.routing import RoutingView
from sb3_flatland.errors import PlanLayoutError, UnknownNameError
from sb3_flatland.evaluation import play_out
from sb3_flatland.levels import get_level
from sb3_flatland.observations.builders import RoutingObservation
from sb3_flatland.observations.conflict_graph import ConflictGraph
from sb3_flatland.observations.mapf import MAPF_LAYOUT_ATTR, PLAN_FEATURES, mapf_space
from sb3_flatland.registry import make_controller
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.views import view_of_space

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, W, Train, build_env  # noqa: E402

SHIELD = SimOptions(shield=True)
#: The passing loop: A east from (1, 1) to (1, 7), B west from (1, 6) to (1, 0), C behind A from step 2.
TRAINS = [Train((1, 1), E, (1, 7)), Train((1, 6), W, (1, 0)), Train((1, 1), E, (1, 7), earliest_departure=2)]
#: Index of the plan's answer (Planned, Deviate, Stop) in the flattened [4, 53] observation.
ANSWER = 3 * 53 + 2


def loop_sim() -> Simulator:
    return Simulator(build_env(rails.passing_loop(), TRAINS, 40), options=SHIELD)


def arrivals(controller, sim: Simulator) -> list:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        controller.reset(sim)
        play_out(controller, sim)
    return [a.arrival_time for a in sim.env.agents]


def plan_copying_model(tmp_path):
    """A saved MaskablePPO router of the plan layout whose logits are 10 x the plan's answer: it copies the plan."""
    import torch
    from sb3_contrib import MaskablePPO

    env = RoutingView(level=0, mapf_layout="plan", shield=True)
    model = MaskablePPO("MlpPolicy", env, n_steps=16, batch_size=16, device="cpu", policy_kwargs={"net_arch": []})
    with torch.no_grad():
        w = model.policy.action_net.weight
        w.zero_()
        model.policy.action_net.bias.zero_()
        for a in range(3):
            w[a, ANSWER + a] = 10.0
    setattr(model, MAPF_LAYOUT_ATTR, "plan")
    model.save(tmp_path / "copy.zip")
    return tmp_path / "copy.zip"


def played(tmp_path, spec: str) -> dict:
    """The metrics of ``spec``'s shielded episode of level 0, seed 2 (the evaluator's)."""
    from sb3_flatland.evaluation import evaluate
    from sb3_flatland.sim.metrics import EpisodeMetrics

    row = evaluate([spec], [0], [2], tmp_path / f"{spec}.csv", progress=False, options=SHIELD)[0]
    return {k: row[k] for k in EpisodeMetrics.field_names()}


# --------------------------------------------------------------------------------------------------- the row
def test_the_plan_row_reads_the_reschedulers_plan_on_the_passing_loop():
    sim = loop_sim()
    builder = RoutingObservation(sim, layout="plan", plan=PlanBeside())
    # Greedy dispatch: A and B enter at step 0 and reach their first routing decisions at step 1.
    while not [d for d in sim.pending if d.kind == DecisionKind.ROUTING]:
        sim.step({d.handle: d.allowed()[0] for d in sim.pending})
    ds = [d for d in sim.pending if d.kind == DecisionKind.ROUTING]
    obs = builder.batch(ds)
    assert obs.shape == (len(ds), 4, 53) and mapf_space("plan").contains(obs[0])
    planner = builder.plan.planner
    answers = planner.act(sim, ds)
    for i, d in enumerate(ds):
        row = obs[i, 3]
        assert row[0] == 1.0  # a plan for every train here
        assert row[2 + answers[d.handle]] == 1.0 and row[2:5].sum() == 1.0
        assert np.all(row[len(PLAN_FEATURES):] == 0.0)
    # Rows 0-2 are the look_through layout's.
    assert np.array_equal(obs[:, :3], RoutingObservation(sim, layout="look_through").batch(ds))


def test_a_router_that_copies_the_plan_is_the_rescheduler_as_router(tmp_path):
    model = PolicyController.load(plan_copying_model(tmp_path))
    assert model.mapf_layout == "plan" and not model.stateless and model.view == "routing"
    ours = arrivals(make_controller(f"greedy+{tmp_path / 'copy.zip'}"), loop_sim())
    assert ours == arrivals(make_controller("greedy+rescheduler"), loop_sim())
    assert ours != arrivals(make_controller("greedy"), loop_sim())  # the plan changes the episode


def test_the_routing_view_copying_the_plan_plays_greedy_plus_rescheduler_on_a_level(tmp_path):
    env = RoutingView(level=0, seeds=[2], shield=True, mapf_layout="plan")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (4, 53) and view_of_space(env.observation_space).name == "routing"
    done = False
    while not done:
        obs, _, done, _, info = env.step(int(np.argmax(obs[3, 2:5])))

    assert info["metrics"] == played(tmp_path, "greedy+rescheduler")
    assert info["metrics"] != played(tmp_path, "greedy")  # the plan changes this episode (it ends 6 steps later)


def test_the_pettingzoo_env_copying_the_plan_plays_greedy_plus_rescheduler_on_a_level(tmp_path):
    env = TrainsParallelEnv(level=0, shield=True, mapf_layout="plan")
    assert env.observation_space("train_0")["routing"].shape == (4, 53)
    obs, infos = env.reset(seed=2)
    routed = 0
    while env.agents:
        actions = {}
        for agent, o in obs.items():
            if o["layer"] == 1:  # dispatch when allowed, as greedy does
                actions[agent] = 0 if o["action_mask"][0] else 1
            elif o["layer"] == 2:  # the plan's answer
                actions[agent] = int(np.argmax(o["routing"][3, 2:5]))
                routed += 1
        obs, _, _, _, infos = env.step(actions)
    assert routed > 0 and env.sim.metrics().as_dict() == played(tmp_path, "greedy+rescheduler")


def test_imitation_data_of_the_plan_layout_labels_the_plans_answer():
    from sb3_flatland.training.trajectories import EpisodeTask, collect_episode

    task = EpisodeTask(level=get_level(0), seed=0, record=("routing",), expert="rescheduler", options=SHIELD,
                       drivers=(("dispatch", "greedy"),), mapf_layout="plan")
    arrays, meta = collect_episode(task)
    obs, labels = arrays["routing__obs"], arrays["routing__expert_action"]
    assert obs.shape[1:] == (4, 53) and len(labels) > 20 and meta["mapf_layout"] == "plan"
    # The expert and the planner beside the recorder plan alike: the row shows the label.
    assert np.array_equal(obs[:, 3, 2:5].argmax(axis=1), labels)


# ------------------------------------------------------------------------------------------------- refusals
def test_the_plan_layout_without_a_planner_or_where_none_runs_is_refused(tmp_path):
    sim = loop_sim()
    with pytest.raises(PlanLayoutError, match="reads a planner run beside the router"):
        RoutingObservation(sim, layout="plan")
    with pytest.raises(UnknownNameError, match="the conflict graph: the 'plan' MAPF layout needs a planner"):
        ConflictGraph(sim, mapf_layout="plan")
    with pytest.raises(UnknownNameError, match="unknown mapf_layout 'plans'"):
        RoutingView(level=0, mapf_layout="plans")


def test_a_router_whose_space_and_layout_disagree_is_refused(tmp_path):
    from sb3_contrib import MaskablePPO

    model = MaskablePPO("MlpPolicy", RoutingView(level=0), n_steps=16, batch_size=16, device="cpu")
    setattr(model, MAPF_LAYOUT_ATTR, "plan")  # a 3-row model claiming the plan's layout
    model.save(tmp_path / "bad.zip")
    with pytest.raises(PlanLayoutError, match=r"observes \(3, 53\) but records the MAPF layout 'plan'.*\(4, 53\)"):
        PolicyController.load(tmp_path / "bad.zip")
