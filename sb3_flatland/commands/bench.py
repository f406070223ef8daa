"""Speed of the simulator against Flatland itself, as ratios measured in one run.

On one level-4 instance (80 trains):

1. simulator time per timestep with greedy controllers (decisions, translation, deadlock detection,
   metrics bookkeeping included) against raw ``RailEnv.step`` with dummy observations, replaying the
   very same Flatland actions on a fresh copy of the env. Target: <= 1.2x (the search-speed issue; 1.5x before).
2. snapshot + restore against one raw step. Target: <= 1x.
3. building the observations of every pending train of a timestep (MAPF for routing, MADS for
   dispatch decisions) against one raw step. Target: <= 1.2x (the search-speed issue; 2x before).
3b. building the conflict graph of a timestep (every present train, its MAPF vector and its most urgent
   neighbours: the joint student's observation) against one raw step. Target: <= 1.5x.
4. prioritised planning time of the instance (default 0.3 s LNS, and without LNS).
5. routing-view decisions per second with a random masked policy (absolute, for orientation).
6. imitation data collection: expert-labelled decisions per second of the ``pp_decisions`` expert recording
   both layers (planning, simulation and observations included; absolute, for orientation).
7. behavioural cloning: training samples per second of the routing MLP (256, 256) on four level-2 episodes,
   one torch thread (absolute, for orientation).
3c. the shield (``Simulator(options=SimOptions(shield=True))``, sim/shield.py): its time per simulated timestep (every call of its rule
   in a shielded greedy episode, route caches filled as met) against a raw step replaying the same Flatland actions,
   at level 4 (target <= 0.2) and on a larger network of 320 trains, 70 x 70 cells, 20 cities (target <= 0.5); and
   the same with ``pp_decisions`` driving (its intended routes in the shield; targets <= 0.3 and <= 1.0), and with
   ``pp_decisions_told`` (which also tells the shield its movers and binds its branches; the planner's own work
   done inside the rule for that is not counted).
8. MCTS: simulations per second at level 2 and the cost of one simulated timestep inside the search (policy
   inference, snapshot/restore and reward included) against a raw step. Target: <= 2.5x (16 simulations x depth 20,
   the shipped priors). The search replays timesteps it has already simulated (``MCTSConfig.reuse``); the same
   search simulating every timestep is printed beside it. And one level-2
   episode of MCTS online (``mcts(4,10,0.9):maze_paper``): decisions searched and skipped as confident, wall time, and its
   wall time against ``maze_paper`` alone on the same episode.

Ratios, not seconds, are the result: these machines are noisy, and both sides run in the same process
one after the other.
"""

from __future__ import annotations

import argparse
import copy
import gc
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

from sb3_flatland.registry import make_controller
from sb3_flatland.levels import SCALE_LEVELS, LevelLike, make_env
from sb3_flatland.sim.simulator import Simulator
from sb3_flatland.sim.options import SimOptions


class _Recorder(Simulator):
    """Simulator that records the Flatland actions it sends, and the time spent in env.step."""

    def __init__(self, *a, **kw):
        self.sent: list[dict] = []
        self.env_time = 0.0
        super().__init__(*a, **kw)

    def _advance(self, action_dict):
        self.sent.append(dict(action_dict))
        return super()._advance(action_dict)


def bench_step(level: int, seed: int, repeats: int, decision_set: str) -> tuple[float, float]:
    """(simulator s/timestep, raw env.step s/timestep), best of ``repeats`` episodes each.

    The garbage of earlier episodes (Flatland's environments hold reference cycles) is collected before each timed
    side, so that neither pays for the other's: without it a full collection lands in every other episode.
    """
    sim_times, raw_times = [], []
    for _ in range(repeats):
        controller = make_controller("greedy")
        env = make_env(level, seed)
        gc.collect()
        t0 = time.perf_counter()
        sim = _Recorder(env, options=SimOptions(decision_set))
        controller.reset(sim)
        while not sim.done:
            sim.step(controller.act(sim, sim.pending))
        sim_times.append((time.perf_counter() - t0) / sim.elapsed_steps)
        raw_times.append(raw_step_time(level, seed, sim.sent))
    return min(sim_times), min(raw_times)


def raw_step_time(level: LevelLike, seed: int, sent: list[dict]) -> float:
    """Seconds per raw ``RailEnv.step`` replaying the Flatland actions ``sent`` (one dict per timestep) on a fresh env."""
    raw = make_env(level, seed)
    gc.collect()
    t0 = time.perf_counter()
    for actions in sent:
        raw.step(actions)
    return (time.perf_counter() - t0) / len(sent)


def bench_snapshot(level: int, seed: int, reps: int) -> tuple[float, float, float]:
    """(snapshot+restore s, ``copy.deepcopy`` of the env s, one raw step s) in the middle of a greedy episode."""
    controller = make_controller("greedy")
    sim = Simulator(make_env(level, seed))
    controller.reset(sim)
    while sim.elapsed_steps < sim.max_episode_steps // 2 and not sim.done:
        sim.step(controller.act(sim, sim.pending))
    actions = sim.auto_actions()
    snaps = []
    t0 = time.perf_counter()
    for _ in range(reps):
        snap = sim.snapshot()
        sim.restore(snap)
        snaps.append(snap)
    snap_time = (time.perf_counter() - t0) / reps
    t0 = time.perf_counter()
    for _ in range(3):
        copy.deepcopy(sim.env)
    deepcopy_time = (time.perf_counter() - t0) / 3
    base = sim.snapshot()
    step_times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        sim.env.step(actions)
        step_times.append(time.perf_counter() - t0)
        sim.restore(base)
    return snap_time, deepcopy_time, statistics.median(step_times)


def bench_routing_view(level: int, seed: int, decisions: int) -> float:
    """Routing-view decisions per second with a random masked policy (env steps only, no learning)."""
    import numpy as np

    from sb3_flatland.envs import RoutingView

    env = RoutingView(level=level, seeds=[seed])
    rng = np.random.default_rng(0)
    env.reset()
    t0 = time.perf_counter()
    for _ in range(decisions):
        _, _, term, _, _ = env.step(int(rng.choice(np.flatnonzero(env.action_masks()))))
        if term:
            env.reset()
    return decisions / (time.perf_counter() - t0)


def _timed_per_timestep(level: int, seed: int, decision_set: str, make_builder, build) -> tuple[float, float]:
    """(``build(builder, pending)``, one raw step) per timestep in s, averaged over the timesteps of a greedy episode
    that have pending decisions; the raw step is timed on the same state (snapshot, step, restore)."""
    controller = make_controller("greedy")
    sim = Simulator(make_env(level, seed), options=SimOptions(decision_set))
    builder = make_builder(sim)
    controller.reset(sim)
    build_t, step_t = [], []
    gc.collect()  # earlier episodes' garbage (see bench_step)
    while not sim.done:
        pending = sim.pending
        t0 = time.perf_counter()
        build(builder, pending)
        build_t.append(time.perf_counter() - t0)
        snap = sim.snapshot()
        actions = sim.auto_actions()
        t0 = time.perf_counter()
        sim.env.step(actions)
        step_t.append(time.perf_counter() - t0)
        sim.restore(snap)
        sim.step(controller.act(sim, pending))
    return statistics.mean(build_t), statistics.mean(step_t)


def bench_observations(level: int, seed: int, decision_set: str) -> tuple[float, float]:
    """(building every pending train's routing and dispatch observations, one raw step) per timestep, in s."""
    from sb3_flatland.observations.builders import DispatchObservation, RoutingObservation
    from sb3_flatland.sim.decisions import DecisionKind

    def build(builders, pending):
        routing, dispatch = builders
        route = [d for d in pending if d.kind == DecisionKind.ROUTING]
        disp = [d for d in pending if d.kind == DecisionKind.DISPATCH]
        if route:
            routing.batch(route)
        if disp:
            dispatch.batch(disp)

    return _timed_per_timestep(level, seed, decision_set, lambda sim: (RoutingObservation(sim), DispatchObservation(sim)), build)


def bench_conflict_graph(level: int, seed: int, decision_set: str) -> tuple[float, float]:
    """(one timestep's conflict graph, one raw step) in s, per timestep."""
    from sb3_flatland.observations.conflict_graph import ConflictGraph

    return _timed_per_timestep(level, seed, decision_set, ConflictGraph, lambda graph, pending: graph.build(pending))


#: The larger network of the shield's bench line (the shield issue's: 320 trains, 70 x 70, 20 cities).
LARGE = SCALE_LEVELS["320"]


def bench_shield(level: LevelLike, seed: int, repeats: int, decision_set: str,
                 controller_spec: str = "greedy") -> tuple[float, float]:
    """(shield s/timestep, raw env.step s/timestep), best of ``repeats`` shielded episodes of ``controller_spec`` each:
    the shield's rule timed inside the simulator (the planner's intended routes included, for ``pp_decisions``), the raw
    step replaying the actions the simulator sent on a fresh env."""
    shield_times, raw_times = [], []
    for _ in range(repeats):
        controller = make_controller(controller_spec)
        env = make_env(level, seed)
        gc.collect()
        sim = _Recorder(env, options=SimOptions(decision_set, True))
        rule, spent = sim.shield.allowed, [0.0]

        def timed(*args, rule=rule, spent=spent):
            t0 = time.perf_counter()
            out = rule(*args)
            spent[0] += time.perf_counter() - t0
            return out

        sim.shield.allowed = timed
        controller.reset(sim)
        told, planner = sim.shield.intent_source, [0.0]
        if told is not None:
            # The planner's own work for the timestep (its moves, which it computes once and then answers from) runs
            # inside the rule when it tells the shield its movers: it is the planner's cost, not the shield's.
            def moving(told=told, planner=planner):
                t0 = time.perf_counter()
                out = told()
                planner[0] += time.perf_counter() - t0
                return out

            sim.shield.intent_source = moving
        while not sim.done:
            sim.step(controller.act(sim, sim.pending))
        shield_times.append((spent[0] - planner[0]) / sim.elapsed_steps)
        raw_times.append(raw_step_time(level, seed, sim.sent))
    return min(shield_times), min(raw_times)


#: The shield's lines: (controller, network, target ratio); the planner's targets are the rescheduler issue's.
SHIELD_LINES = (("greedy", "level", 0.2), ("greedy", "large", 0.5), ("pp_decisions", "level", 0.3),
                ("pp_decisions", "large", 1.0), ("pp_decisions_told", "level", 0.3), ("pp_decisions_told", "large", 1.0),
                ("rescheduler", "level", 0.3), ("rescheduler", "large", 1.0))


def print_shield(level: int, seed: int, repeats: int, ds: str) -> None:
    for spec, network, target in SHIELD_LINES:
        lvl, reps = (level, repeats) if network == "level" else (LARGE, max(1, repeats // 2))
        shield_t, raw_t = bench_shield(lvl, seed, reps, ds, spec)
        name = f"level {lvl}" if isinstance(lvl, int) else f"{LARGE.n_trains} trains, {LARGE.width}x{LARGE.height}, {LARGE.n_cities} cities"
        print(f"shield ({name}, {spec}) {shield_t * 1e3:.3f} ms/timestep, raw step {raw_t * 1e3:.2f} ms")
        print(f"  ratio shield / step             = {shield_t / raw_t:.2f}  (target <= {target})")


def print_conflict_graph(level: int, seed: int, ds: str) -> None:
    graph_t, raw_t = bench_conflict_graph(level, seed, ds)
    print(f"conflict graph of a timestep (level {level}) {graph_t * 1e3:.2f} ms, raw step {raw_t * 1e3:.2f} ms")
    print(f"  ratio conflict graph / step     = {graph_t / raw_t:.2f}  (target <= 1.5)")


def bench_pp_planning(level: int, seeds: range) -> tuple[float, float, float]:
    """(mean planning time with the default LNS, without LNS, one raw step) in s, over ``seeds`` of ``level``."""
    from sb3_flatland.controllers.pp import PrioritisedPlanningController

    with_lns, without, steps = [], [], []
    for seed in seeds:
        for lns, out in ((None, with_lns), (0.0, without)):
            ctrl = PrioritisedPlanningController() if lns is None else PrioritisedPlanningController(lns_time_s=lns)
            sim = Simulator(make_env(level, seed), skip_steps=False)
            t0 = time.perf_counter()
            ctrl.reset(sim)
            out.append(time.perf_counter() - t0)
        actions = sim.auto_actions()
        t0 = time.perf_counter()
        sim.env.step(actions)
        steps.append(time.perf_counter() - t0)
    return statistics.mean(with_lns), statistics.mean(without), statistics.mean(steps)


def bench_repair(level: int, seeds: range, epsilon: float = 0.02) -> tuple[float, float, float, float]:
    """(repair s/event, repair events/episode, full replan s/event, full replans/episode) of ``pp_decisions`` under
    foreign answers (``perturbed(EPSILON)``, both layers), once repairing and once replanning everyone."""
    from sb3_flatland.controllers.perturbed import PerturbedController
    from sb3_flatland.controllers.pp_decisions import PPDecisionController
    from sb3_flatland.evaluation import run_episode

    out = []
    for repair in (True, False):
        events, seconds = 0, 0.0
        for seed in seeds:
            expert = PPDecisionController(repair=repair)
            spent = [0.0]
            if not repair:  # time the full replans alone
                inner = expert.planner._full_replan

                def timed(sim: Simulator, inner=inner, spent=spent) -> None:
                    t0 = time.perf_counter()
                    inner(sim)
                    spent[0] += time.perf_counter() - t0

                expert.planner._full_replan = timed
            run_episode(PerturbedController(expert, epsilon), Simulator(make_env(level, seed)))
            st = expert.planner.stats
            events += st["repairs"] if repair else st["full_replans"]
            seconds += st["repair_time_s"] if repair else spent[0]
        out.append((seconds / max(events, 1), events / len(seeds)))
    return out[0][0], out[0][1], out[1][0], out[1][1]


def bench_decisions_per_episode(level: int, seeds: range) -> dict[str, float]:
    """Mean decisions per episode of the ``pp_decisions`` expert under each decision set (what a policy answers)."""
    from sb3_flatland.evaluation import run_episode
    from sb3_flatland.sim.decision_sets import DECISION_SETS

    out = {}
    for name in DECISION_SETS:
        counts = [run_episode(make_controller("pp_decisions"), Simulator(make_env(level, s), options=SimOptions(name))).n_decisions
                  for s in seeds]
        out[name] = statistics.mean(counts)
    return out


def bench_collection(level: int, seeds: range, decision_set: str) -> tuple[float, int]:
    """(expert-labelled decisions per second, decisions) of ``pp_decisions`` collecting ``seeds`` of ``level``
    with both layers recorded, as ``scripts/train_bc.py`` collects them (one process)."""
    from sb3_flatland.levels import get_level
    from sb3_flatland.training.trajectories import LAYERS, EpisodeTask, collect_episode

    n, total = 0, 0.0
    for seed in seeds:
        task = EpisodeTask(level=get_level(level), seed=seed, record=tuple(LAYERS), options=SimOptions(decision_set))
        t0 = time.perf_counter()
        arrays, _ = collect_episode(task)
        total += time.perf_counter() - t0
        n += sum(int(arrays[f"{layer}__mask"].shape[0]) for layer in task.record)
    return n / total, n


def bench_bc(seeds: range, decision_set: str, epochs: int = 3) -> tuple[float, int, int]:
    """(training samples per second, training samples per epoch, torch threads) of behavioural cloning of the
    routing MLP (256, 256) on level-2 ``pp_decisions`` episodes, stored as shards and loaded back as train_bc.py
    does, with one torch thread (train_bc.py's default)."""
    import tempfile

    import torch

    from sb3_flatland.levels import get_level
    from sb3_flatland.training.bc import BCConfig, behaviour_clone, new_model
    from sb3_flatland.training.trajectories import EpisodeTask, collect_episode, load_dataset, write_shard

    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            task = EpisodeTask(level=get_level(2), seed=seed, record=("routing",), options=SimOptions(decision_set))
            write_shard(Path(tmp) / task.shard_name, *collect_episode(task))
        dataset = load_dataset([tmp], "routing")
    model = new_model("routing", "MlpPolicy", {"net_arch": [256, 256]}, decision_set=decision_set)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = behaviour_clone(model, dataset, BCConfig(epochs=epochs, batch_size=512, val_fraction=0.0), progress=False)
    finally:
        torch.set_num_threads(threads)
    return result.samples_per_s, result.n_train, 1


def bench_mcts(level: int, seed: int, decision_set: str, simulations: int = 16, depth: int = 20,
               reuse: bool = True) -> tuple[float, float, int]:
    """(simulations per second, seconds per simulated timestep, timesteps simulated) of MCTS searching the first
    routing decisions with a choice of a ``maze_paper``-driven episode, the shipped policies as priors and roll-out policy
    (their inference included); ``reuse``: replay the timesteps a search has already simulated (the default)."""
    from sb3_flatland.sim.decisions import DecisionKind
    from sb3_flatland.controllers.mcts_planner import MCTSConfig, MCTSPlanner

    base = make_controller("maze_paper")
    sim = Simulator(make_env(level, seed), options=SimOptions(decision_set))
    base.reset(sim)
    planner = MCTSPlanner(base, MCTSConfig(n_simulations=simulations, depth=depth, reuse=reuse))
    searched, total, steps = 0, 0.0, 0
    while not sim.done and searched < 3:
        pending = sim.pending
        choice = [d for d in pending if d.kind == DecisionKind.ROUTING and d.mask.sum() > 1]
        if choice and sim.elapsed_steps > 10:
            t0 = time.perf_counter()
            result = planner.search(sim, choice[0])
            total += time.perf_counter() - t0
            steps += result.timesteps
            searched += 1
        sim.step(base.act(sim, pending) if pending else {})
    return searched * simulations / total, total / max(steps, 1), steps


def bench_mcts_online(level: int, seed: int, decision_set: str, spec: str = "mcts(4,10,0.9):maze_paper") -> tuple[int, int, float, float]:
    """(decisions searched, decisions with a choice skipped as confident, seconds, success rate) of one episode of
    the controller ``spec`` (validation seed ``seed``); a controller that does not search reports 0 and 0."""
    from sb3_flatland.evaluation import make_simulator, run_episode

    controller = make_controller(spec)
    sim = make_simulator(controller, level, seed, options=SimOptions(decision_set))
    t0 = time.perf_counter()
    m = run_episode(controller, sim)
    wall = time.perf_counter() - t0
    return getattr(controller, "searches", 0), getattr(controller, "skipped", 0), wall, m.n_arrived / m.n_trains


def print_mcts(seed: int, ds: str) -> None:
    """Item 8: MCTS simulations per second and the cost of a simulated timestep at level 2, and one episode of
    MCTS online."""
    sims_s, per_t, n_t = bench_mcts(2, seed, ds)
    every_s, every_t, _ = bench_mcts(2, seed, ds, reuse=False)
    raw_2 = bench_step(2, seed, 1, ds)[1]
    print(f"MCTS at level 2 (16 simulations x depth 20, maze_paper priors): {sims_s:.1f} simulations/s, {per_t * 1e3:.2f} ms per "
          f"simulated timestep ({n_t} timesteps), raw step {raw_2 * 1e3:.2f} ms")
    print(f"  ratio simulated timestep / step = {per_t / raw_2:.2f}  (target <= 2.5)")
    print(f"  without replaying repeated timesteps (reuse=False, the same search): {every_s:.1f} simulations/s, "
          f"ratio {every_t / raw_2:.2f}")
    searched, skipped, wall, success = bench_mcts_online(2, 900, ds)
    _, _, base_wall, base_success = bench_mcts_online(2, 900, ds, spec="maze_paper")
    print(f"MCTS online, mcts(4,10,0.9):maze_paper, one level-2 episode (seed 900): {searched} decisions searched, {skipped} "
          f"skipped as confident, {wall:.1f} s, success {success:.2f}")
    print(f"  ratio to maze_paper alone on the same episode = {wall / base_wall:.0f}  ({base_wall:.2f} s, success {base_success:.2f})")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench.py", description=__doc__.split("\n")[0])
    parser.add_argument("--level", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=5, help="episodes per side; the best is kept")
    parser.add_argument("--decision-set", default="signals", help="decision set of the simulator and observation timings")
    parser.add_argument("--only-mcts", action="store_true", help="only the MCTS lines (item 8)")
    parser.add_argument("--only-graph", action="store_true", help="only the conflict-graph line (item 3b)")
    parser.add_argument("--only-shield", action="store_true", help="only the shield's lines (item 3c)")
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    print(f"machine: {platform.platform()}, {_cpu_model()}, {os.cpu_count()} CPUs, Python {sys.version.split()[0]}")
    ds = args.decision_set
    if args.only_mcts:
        print_mcts(args.seed, ds)
        return 0
    if args.only_graph:
        print_conflict_graph(args.level, args.seed, ds)
        return 0
    if args.only_shield:
        print_shield(args.level, args.seed, args.repeats, ds)
        return 0
    sim_t, raw_t = bench_step(args.level, args.seed, args.repeats, ds)
    print(f"level {args.level} seed {args.seed}, decision set {ds}: simulator {sim_t * 1e3:.2f} ms/timestep, raw RailEnv.step {raw_t * 1e3:.2f} ms/timestep")
    print(f"  ratio simulator / raw step      = {sim_t / raw_t:.2f}  (target <= 1.2)")
    snap_t, deep_t, step_t = bench_snapshot(args.level, args.seed, reps=200)
    print(f"snapshot+restore {snap_t * 1e3:.3f} ms, copy.deepcopy(env) {deep_t * 1e3:.1f} ms, one raw step {step_t * 1e3:.3f} ms")
    print(f"  ratio snapshot+restore / step   = {snap_t / step_t:.2f}  (target <= 1.0)")
    print(f"  ratio deepcopy(env) / step      = {deep_t / step_t:.1f}  (what snapshot/restore replaces)")
    obs_t, raw_t = bench_observations(args.level, args.seed, ds)
    print(f"observations of all pending trains {obs_t * 1e3:.2f} ms/timestep, raw step {raw_t * 1e3:.2f} ms")
    print(f"  ratio observations / step       = {obs_t / raw_t:.2f}  (target <= 1.2)")
    print_conflict_graph(args.level, args.seed, ds)
    print_shield(args.level, args.seed, args.repeats, ds)
    pp_t, pp0_t, step_t = bench_pp_planning(args.level, range(args.seed, args.seed + 5))
    print(f"prioritised planning of a level-{args.level} instance (5 seeds): {pp_t:.3f} s with LNS, {pp0_t:.3f} s without")
    rep_t, rep_n, full_t, full_n = bench_repair(args.level, range(args.seed, args.seed + 3))
    print(f"plan repair under 2% foreign answers, level {args.level} (3 seeds): {rep_t * 1e3:.0f} ms/repair "
          f"({rep_n:.0f} per episode); replanning everyone instead {full_t * 1e3:.0f} ms/replan ({full_n:.0f} per episode)")
    print(f"  ratio repair / full replan      = {rep_t / max(full_t, 1e-9):.2f}  (per event; no target yet)")
    per_set = bench_decisions_per_episode(args.level, range(args.seed, args.seed + 3))
    print(f"decisions per level-{args.level} episode of pp_decisions (3 seeds): "
          + ", ".join(f"{k} {v:.0f}" for k, v in per_set.items()))
    rate = bench_routing_view(args.level, args.seed, decisions=2000)
    print(f"routing view, random masked policy: {rate:.0f} decisions/s at level {args.level}")
    seeds = range(args.seed, args.seed + 2)
    rate, n = bench_collection(args.level, seeds, ds)
    print(f"collection, pp_decisions expert recording both layers: {rate:.0f} expert-labelled decisions/s at level {args.level} "
          f"({n} decisions, 2 seeds)")
    print_mcts(args.seed, ds)
    rate, n, threads = bench_bc(range(args.seed, args.seed + 4), ds)
    # The thread count matters: torch's pool of 2 threads on 2 busy cores runs many times slower than 1 thread.
    print(f"behavioural cloning, routing MLP (256, 256): {rate:.0f} samples/s ({n} samples x 3 epochs, 4 level-2 episodes, "
          f"{threads} torch thread)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
