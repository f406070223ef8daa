"""Multi-agent PPO with RLlib on the trains' parallel env: one policy for dispatching, one for routing.

Example (the optional extra: ``pip install -e ".[rllib]"``, or ``make rllib``)::

    python scripts/train_rllib.py --level 0 --iterations 10 --out results/rllib_level0

RLlib sees each train as two agents, ``dispatch_H`` while train H waits off the map and ``routing_H`` once it runs,
so the policy mapping by layer (``dispatch_*`` -> the dispatch policy, ``routing_*`` -> the routing policy) holds for
a whole episode, as RLlib requires. Only trains with a pending decision are in a step's observations (decision
skipping); their observation is ``{"observations": the MADS (flattened) or MAPF observation, "action_mask": ...}`` and
RLlib's action-masking PPO module (``ray.rllib.examples``) keeps masked actions out. Rewards: the global reward of each
step, paid to every train agent still running (RLlib sums it for agents that did not act).

After every iteration both policies answer the validation seeds greedily (argmax of the masked logits) and the
success rate is written to ``OUT/curve.csv`` / ``.md`` / ``.png`` with the command and revision; checkpoints go to
``OUT/checkpoint`` (the last iteration; ``--resume`` continues from there) and ``OUT/best`` (the best validated
iteration, as SB3's ``best_model.zip``). Ctrl-C keeps the last checkpoint.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from sb3_flatland.cli import (
    ArgumentParser, add_sim_options, add_speed_profile_option, command_line, fail, one_level, positive_int, sim_options, with_speed_profile,
)

from sb3_flatland.sim.decisions import N_ACTIONS, DecisionKind
from sb3_flatland.views import LAYER_VIEWS

#: The two per-train policies, by the name of their layer's view, and the decision kind each answers.
KINDS = {view.name: kind for kind, view in LAYER_VIEWS.items()}
LAYERS = tuple(KINDS)


def make_env_class():
    """The RLlib ``MultiAgentEnv`` over :class:`~sb3_flatland.envs.TrainsParallelEnv` (built here: RLlib is optional)."""
    import gymnasium as gym
    import numpy as np
    from ray.rllib.env.multi_agent_env import MultiAgentEnv

    from sb3_flatland.envs.multi_agent import DISPATCH, IDLE, TrainsParallelEnv
    from sb3_flatland.levels import get_level

    class RLlibTrainsEnv(MultiAgentEnv):
        """``env_config``: ``level``, ``seeds`` (level seeds cycled through; default: drawn), and the options of
        :class:`TrainsParallelEnv` (``decision_set``, ``shield``)."""

        #: Decisions answered in the training envs of this process (the local env runner's), the curve's x axis.
        trained_decisions = 0

        def __init__(self, config: dict | None = None) -> None:
            config = dict(config or {})
            self.seeds = list(config.pop("seeds", []))
            self.validation = bool(config.pop("validation", False))
            self.env = TrainsParallelEnv(config.pop("level", 0), **config)
            space = self.env.observation_space("train_0")
            self._spaces = {"dispatch": space["dispatch"], "routing": space["routing"]}
            n = get_level(self.env.level).n_trains
            self.possible_agents = [f"{layer}_{h}" for h in range(n) for layer in LAYERS]
            self.agents = []
            self.observation_spaces, self.action_spaces = {}, {}
            for agent in self.possible_agents:
                layer = agent.split("_", 1)[0]
                self.observation_spaces[agent] = gym.spaces.Dict({
                    "observations": gym.spaces.flatten_space(self._spaces[layer]),
                    "action_mask": gym.spaces.Box(0.0, 1.0, (N_ACTIONS[KINDS[layer]],), np.float32),
                })
                self.action_spaces[agent] = gym.spaces.Discrete(N_ACTIONS[KINDS[layer]])
            self._episode = 0
            super().__init__()

        def reset(self, *, seed=None, options=None):
            if self.seeds:
                seed = self.seeds[self._episode % len(self.seeds)]
            self._episode += 1
            obs, _ = self.env.reset(seed=seed)
            self._live: set[str] = set()
            self._last: dict[str, dict] = {}
            out = self._pending(obs)
            self.agents = sorted(self._live)
            return out, {a: {} for a in out}

        def _pending(self, obs: dict) -> dict:
            """RLlib observations of the trains with a pending decision (they join ``_live`` on their first)."""
            out = {}
            for train, o in obs.items():
                if o["layer"] == IDLE:
                    continue
                layer = LAYER_VIEWS[DecisionKind.DISPATCH if o["layer"] == DISPATCH else DecisionKind.ROUTING].name
                agent = f"{layer}_{train.split('_', 1)[1]}"
                n = N_ACTIONS[KINDS[layer]]
                out[agent] = {"observations": gym.spaces.flatten(self._spaces[layer], o[layer]).astype(np.float32),
                              "action_mask": o["action_mask"][:n].astype(np.float32)}
                self._live.add(agent)
                self._last[agent] = out[agent]
            return out

        def step(self, action_dict):
            if not self.validation:
                type(self).trained_decisions += len(action_dict)
            actions = {f"train_{a.split('_', 1)[1]}": int(v) for a, v in action_dict.items()}
            obs, rewards, terminated, truncated, infos = self.env.step({a: actions.get(a, 0) for a in self.env.agents})
            reward = next(iter(rewards.values())) if rewards else 0.0
            out = self._pending(obs)
            over = not self.env.agents
            term, trunc = {}, {}
            for agent in sorted(self._live):
                layer, h = agent.split("_", 1)
                train = f"train_{h}"
                departed = KINDS[layer] == DecisionKind.DISPATCH and self.env.sim.departure_step[int(h)] >= 0
                ended = terminated.get(train, False) or truncated.get(train, False)
                if departed or ended or over:
                    # An agent that is done gets its last observation once more, as RLlib requires.
                    out.setdefault(agent, self._last[agent])
                    term[agent] = departed or terminated.get(train, False) or (over and not truncated.get(train, False))
                    trunc[agent] = not term[agent]
            self.agents = sorted(set(out) | self._live)  # the agents of this step, those that end in it included
            self._live -= set(term)
            rew = {a: reward for a in self.agents}
            term["__all__"] = over
            trunc["__all__"] = False
            info = {a: {} for a in out}
            if over:
                self.metrics = next(iter(infos.values()))["metrics"]
            return out, rew, term, trunc, info

    return RLlibTrainsEnv


def greedy_success(algo, env_class, level, seeds, decision_set: str, shield: bool) -> float:
    """Mean success of both learned policies answering greedily (argmax of the masked logits) on ``seeds``."""
    import numpy as np
    import torch

    modules = {layer: algo.get_module(layer) for layer in LAYERS}
    successes = []
    for seed in seeds:
        env = env_class({"level": level, "seeds": [seed], "decision_set": decision_set, "shield": shield, "validation": True})
        obs, _ = env.reset()
        over = False
        while not over:
            actions = {}
            for agent, o in obs.items():
                if agent not in env._live:
                    continue
                batch = {"obs": {k: torch.as_tensor(v[None]) for k, v in o.items()}}
                with torch.no_grad():
                    logits = modules[agent.split("_", 1)[0]].forward_inference(batch)["action_dist_inputs"][0].numpy()
                actions[agent] = int(np.argmax(np.where(o["action_mask"] > 0, logits, -np.inf)))
            obs, _, term, _, _ = env.step(actions)
            over = term["__all__"]
        successes.append(env.metrics["success_rate"])
    return float(np.mean(successes))


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="train_rllib.py", description="Multi-agent PPO (RLlib) on the trains' parallel env.")
    parser.add_argument("--level", default="0", help="level id (default 0)")
    add_speed_profile_option(parser)
    parser.add_argument("--iterations", type=positive_int, default=10, help="PPO iterations (default 10)")
    parser.add_argument("--batch", type=positive_int, default=2000, help="decisions per iteration (default 2000)")
    parser.add_argument("--lr", type=float, default=1e-4, help="learning rate (default 1e-4)")
    parser.add_argument("--entropy", type=float, default=0.01, help="entropy coefficient (default 0.01)")
    parser.add_argument("--epochs", type=positive_int, default=3, help="SGD epochs per batch (default 3)")
    parser.add_argument("--val-seeds", type=positive_int, default=10, help="validation seeds 900.. (default 10)")
    add_sim_options(parser)  # --decision-set, --shield: the env's simulator (training and validation)
    parser.add_argument("--seed", type=int, default=0, help="RLlib's seed (default 0)")
    parser.add_argument("--out", default="logs/rllib/level0", help="output folder (curve, checkpoint, command)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint")
    args = parser.parse_args(argv)

    try:
        import ray
        from ray.rllib.algorithms.ppo import PPOConfig
        from ray.rllib.algorithms.ppo.torch.ppo_torch_rl_module import PPOTorchRLModule
        from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
        from ray.rllib.core.rl_module.rl_module import RLModuleSpec
        from ray.rllib.examples.rl_modules.classes.action_masking_rlm import ActionMaskingTorchRLModule
        from ray.tune.registry import register_env
    except ImportError as exc:
        fail(parser.prog, f"RLlib is not installed ({exc}); pip install -e '.[rllib]' (or make rllib)")
    level = one_level(parser.prog, with_speed_profile(parser.prog, [args.level], args.speed_profile)[0]).name
    options = sim_options(parser.prog, args)
    out = Path(args.out)
    checkpoint = (out / "checkpoint").resolve()
    if args.resume and not checkpoint.is_dir():
        fail(parser.prog, f"--resume: no checkpoint in {out}")
    out.mkdir(parents=True, exist_ok=True)

    class MaskedPPOModule(ActionMaskingTorchRLModule):
        """RLlib's action-masking PPO module (its example), built the way this RLlib version builds modules."""

        def __init__(self, *, observation_space, action_space, **kwargs):
            self.observation_space_with_mask = observation_space
            self._checked_observations = False
            PPOTorchRLModule.__init__(self, observation_space=observation_space["observations"],
                                      action_space=action_space, **kwargs)

        def compute_values(self, batch, embeddings=None):
            # The learner asks again for values of a batch the example's module already split into observations and
            # mask (in this RLlib version): split only once.
            if isinstance(batch["obs"], dict):
                return super().compute_values(batch, embeddings)
            return PPOTorchRLModule.compute_values(self, batch, embeddings)

    env_class = make_env_class()
    register_env("sb3_flatland_trains", lambda cfg: env_class(cfg))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    module = RLModuleSpec(module_class=MaskedPPOModule,
                          model_config={"head_fcnet_hiddens": [64, 64], "head_fcnet_activation": "tanh"})
    config = (
        PPOConfig()
        .environment("sb3_flatland_trains", env_config={"level": level, "decision_set": options.decision_set,
                                                        "shield": options.shield})
        # Whole episodes per batch: RLlib 2.40 fails to finalise an episode cut while some agents wait for their next
        # observation (which decision skipping makes the rule here).
        .env_runners(num_env_runners=0, batch_mode="complete_episodes")
        .multi_agent(policies=set(LAYERS), policy_mapping_fn=lambda agent, episode, **kw: agent.split("_", 1)[0])
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={layer: module for layer in LAYERS}))
        .training(train_batch_size_per_learner=args.batch, minibatch_size=256, num_epochs=args.epochs, lr=args.lr,
                  entropy_coeff=args.entropy)
        .debugging(seed=args.seed)
    )
    algo = config.build()
    curve_csv = out / "curve.csv"
    rows = []
    if args.resume:
        algo.restore(str(checkpoint))
        rows = [line.split(",") for line in curve_csv.read_text().splitlines()[1:]] if curve_csv.exists() else []
    val_seeds = range(900, 900 + args.val_seeds)
    if not rows:
        rows.append(["0", "0", f"{greedy_success(algo, env_class, level, val_seeds, options.decision_set, options.shield):.4f}", "0"])
        print(f"iteration 0: validation success {rows[-1][2]}")
    done_before = int(rows[-1][1])  # decisions of the iterations already in the curve (a resumed run)
    start = time.perf_counter() - float(rows[-1][3])
    try:
        for it in range(len(rows), args.iterations + 1):
            algo.train()
            steps = done_before + env_class.trained_decisions
            success = greedy_success(algo, env_class, level, val_seeds, options.decision_set, options.shield)
            best = max(float(r[2]) for r in rows)
            rows.append([str(it), str(int(steps)), f"{success:.4f}", f"{time.perf_counter() - start:.1f}"])
            algo.save(str(checkpoint))
            if success > best:  # the best validated policies, as SB3's best_model.zip
                algo.save(str(out.resolve() / "best"))
            curve_csv.write_text("iteration,decisions,validation_success,wall_s\n" + "\n".join(",".join(r) for r in rows) + "\n")
            print(f"iteration {it}: {int(steps)} decisions, validation success {success:.3f}")
    except KeyboardInterrupt:
        print(f"\ninterrupted; the last checkpoint is in {checkpoint} (--resume continues)", file=sys.stderr)
    finally:
        algo.stop()
        ray.shutdown()
    write_report(out, rows, level, command_line(__file__, argv))
    return 0


def write_report(out: Path, rows: list[list[str]], level: str, command: str) -> None:
    """``OUT/command.txt`` and the curve as ``OUT/curve.md`` (with the command and revision) and ``OUT/curve.png``."""
    import matplotlib

    from sb3_flatland.reporting import git_revision, provenance, save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (out / "command.txt").write_text(command + "\n")
    lines = [f"# Multi-agent PPO (RLlib), level {level}: validation success per iteration\n",
             "Both policies answer greedily on validation seeds 900+ after each iteration (iteration 0: untrained).\n",
             "| iteration | decisions | validation success | wall s |", "|---|---|---|---|"]
    lines += [f"| {r[0]} | {r[1]} | {float(r[2]):.3f} | {r[3]} |" for r in rows]
    best = max(rows[1:] or rows, key=lambda r: float(r[2]))
    lines.append(f"\nBest: iteration {best[0]} ({float(best[2]):.3f}, checkpoint `best/`); first iteration "
                 f"{float(rows[min(1, len(rows) - 1)][2]):.3f}; last {float(rows[-1][2]):.3f}.")
    (out / "curve.md").write_text("\n".join(lines) + "\n\n" + provenance(command, [git_revision()]) + "\n")
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot([int(r[1]) for r in rows], [float(r[2]) for r in rows], marker="o")
    ax.set_xlabel("decisions trained")
    ax.set_ylabel("validation success")
    ax.set_title(f"RLlib multi-agent PPO, level {level}")
    save_figure(fig, out / "curve.png")
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
