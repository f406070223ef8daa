# MaskablePPO hyper-parameters, rl-zoo3 layout: one section per view.
# Non-algorithm keys: n_timesteps, n_envs, policy, env_kwargs, eval_freq, checkpoint_freq.
# policy_kwargs.features_extractor names an extractor of sb3_flatland.nets (mads, mapf) or flatten.
# The defaults are sized to train in about 10 minutes on a 2-core CPU; zoo_configs/maskable_ppo_paper.yml
# has the paper-sized networks (MAPF: 512-wide, 16 heads; MADS: 128-wide) for longer runs.

routing:
  # make run (level 3, --shield --credit train --timesteps 80000): clone pp_decisions behind the greedy dispatcher
  # (--init pp_decisions, the warm_start below), then fine-tune with PPO. With the global reward PPO left the clone
  # where it was; with per-train credit it climbs from the clone to greedy routing's level (results/ppo_credit/).
  # A fresh policy here peaked at 10k decisions and collapsed to 0.01 validation success by
  # 30k under the signals decision set (results/optuna/routing_ppo_tpe_*); from a clone, PPO starts near the
  # expert and moves slowly (low learning rate, few epochs, a KL stop) after a critic-only warm-up.
  n_timesteps: 40000
  n_envs: 2
  policy: MlpPolicy
  # For a fresh policy (no --init): start near the greedy router (Planned ~58%) and explore Stop/Deviate from there.
  action_prior: [1.0, 0.0, 0.0]
  # An arrival is worth twice a deadlock: otherwise "nobody moves" scores like greedy routing. look_through: at a
  # holding decision the observation shows the section beyond the junction that holding the train protects.
  env_kwargs: {reward: {arrival: 2.0}, mapf_layout: look_through}
  # --init EXPERT: behavioural cloning of the expert's routing behind the partner (sb3_flatland/training/warm_start.py).
  warm_start:
    episodes: 80
    iterations: 1
    beta: [1.0]
    validation_seeds: 10
    bc: {epochs: 30, batch_size: 256, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: none}
  # Decisions of critic-only training at the start of a run from --init (the clone has no trained value head).
  critic_warmup: 10000
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  # From the clone, 1e-4 (KL stop 0.02) lowered validation success from 0.50 to 0.42 within 50k decisions, and
  # 3e-4 or the Optuna study's 5.3e-4 with 6 epochs faster (0.14 at 10k): PPO on the global reward moves the
  # clone away from the expert faster than it improves it. 3e-5 with a KL stop of 0.01 keeps it where it starts.
  learning_rate: 3.0e-5
  ent_coef: 0.0
  clip_range: 0.1
  target_kl: 0.01
  eval_freq: 10000
  # Validation on 20 seeds (900-919): on 10, the success of one policy moved by +-0.05 from one evaluation to the next.
  eval_episodes: 20
  checkpoint_freq: 10000
  # The imitation agent's routing network (zoo_configs/bc.yml), so that its clones load too.
  policy_kwargs:
    net_arch: [256, 256]

dispatch:
  n_timesteps: 30000
  n_envs: 2
  policy: MultiInputPolicy
  # A mild Dispatch prior: the deterministic policy starts as greedy dispatching and the sampled one
  # dispatches with P ~ 0.62 per timestep, so that holding a train back gets explored. The earlier Wait
  # prior [0, 0.5] made the deterministic (validated) policy dispatch nobody (success 0.00) from the start.
  action_prior: [0.5, 0.0]
  # Same objective as the routing agent it is trained with (hierarchical baseline).
  env_kwargs: {reward: {arrival: 2.0}}
  n_steps: 512
  batch_size: 128
  n_epochs: 5
  # Undiscounted Monte-Carlo returns: a waiting train is asked every timestep and a never-dispatched
  # train's cost is paid at the end, hundreds of decisions later. With gamma 0.995 that cost vanished
  # and training drifted from "dispatch all" (validation return 0.63) to "dispatch none" (-0.45);
  # with gamma 1 but GAE lambda 0.95 it still did (the critic explained < 25% of the return's variance,
  # too little to carry the end-of-episode cost back), so the advantage is the full return minus V.
  gamma: 1.0
  gae_lambda: 1.0
  # 3e-4 without a KL stop peaked at 20k decisions and fell after; 1e-4 with target_kl 0.01 keeps each update small.
  learning_rate: 1.0e-4
  target_kl: 0.01
  ent_coef: 0.01
  eval_freq: 10000
  eval_episodes: 20
  checkpoint_freq: 10000
  policy_kwargs:
    features_extractor: mads
    features_extractor_kwargs: {embed_dim: 64, net_arch: [128, 64], activation: tanh}
    net_arch: [64]

monolithic:
  n_timesteps: 50000
  n_envs: 2
  policy: MlpPolicy
  # The first run (arrival 1, no prior, gamma 0.995) learned never to dispatch: a fresh policy
  # turns off its path at random, its departures deadlock, and a never-dispatched train's cost is
  # paid at the end, hundreds of decisions later (waiting trains are asked every timestep).
  # Favour MOVE_FORWARD (dispatch off the map, straight on), pay an arrival double, don't discount.
  action_prior: [0.0, 0.0, 2.0, 0.0, 0.0]
  # Per-train credit (TrainCreditPPO): each train's decisions are paid its own outcome. With the global reward this
  # section peaked at 0.38 validation success by 20k decisions and ended at 0.19 after 120k; with per-train credit
  # it peaked at 0.48 and ended at 0.45 after 150k (results/no_collapse/).
  env_kwargs: {reward: {arrival: 2.0, credit: train}}
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 1.0
  gae_lambda: 0.95
  # On the global reward this view fell to "dispatch nobody" when trained long (results/no_collapse/README.md): at a constant
  # 1e-3 (results/monolithic_level1) it peaked mid-run and degraded; at 3e-4 or 1e-4 with KL stops, and with a
  # cancellation charge and Monte-Carlo advantages, it never rose above 0.18 validation success and ended at 0.00.
  # A linear decay from 1e-3 learns first (0.38 at 20k of 120k decisions) and moves less as it goes; the run
  # keeps its best validation checkpoint as best_model.zip.
  learning_rate: lin_1.0e-3
  ent_coef: 0.03
  eval_freq: 10000
  eval_episodes: 20
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch: [256, 128]

timestep:
  # The joint student (sb3_flatland/nets/joint.py): one step answers every pending decision of a simulator timestep.
  # Start it from a behavioural clone (scripts/train_bc.py --conf zoo_configs/joint_probe.yml --view joint_...,
  # then --init RUN/timestep.zip); policy_kwargs must be the clone's. n_slots 50 holds levels 0-3 (80 for level 4).
  n_timesteps: 20000
  n_envs: 2
  policy: JointPolicy
  env_kwargs: {reward: {arrival: 2.0}, mapf_layout: look_through, n_slots: 50}
  # The clone's value head is untrained: fit it first (the graph extractor and the heads frozen).
  critic_warmup: 4000
  n_steps: 512
  batch_size: 64
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  # As for the routing clone: small, KL-stopped steps, so that PPO starts where the clone is.
  learning_rate: 3.0e-5
  ent_coef: 0.0
  clip_range: 0.1
  target_kl: 0.01
  eval_freq: 5000
  eval_episodes: 20
  checkpoint_freq: 5000
  policy_kwargs: {embed_dim: 64, n_heads: 4, n_rounds: 2, use_edges: true}
