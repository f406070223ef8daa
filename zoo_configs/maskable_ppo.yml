# MaskablePPO hyper-parameters, rl-zoo3 layout: one section per view.
# Non-algorithm keys: n_timesteps, n_envs, policy, env_kwargs, eval_freq, checkpoint_freq.
# policy_kwargs.features_extractor names an extractor of sb3_flatland.nets (mads, mapf) or flatten.
# The defaults are sized to train in about 10 minutes on a 2-core CPU; zoo_configs/maskable_ppo_paper.yml
# has the paper-sized networks (MAPF: 512-wide, 16 heads; MADS: 128-wide) for longer runs.

routing:
  n_timesteps: 50000
  n_envs: 2
  policy: MlpPolicy
  # Start near the greedy router (Planned ~58%) and explore Stop/Deviate from there.
  action_prior: [1.0, 0.0, 0.0]
  # An arrival is worth twice a deadlock: otherwise "nobody moves" scores like greedy routing.
  env_kwargs: {reward: {arrival: 2.0}}
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 1.0e-3
  ent_coef: 0.005
  clip_range: 0.2
  eval_freq: 10000
  checkpoint_freq: 10000
  # A plain MLP over the flattened [3, 53] observation learns fastest within the 10-minute budget
  # (in a 50k-decision comparison it led the small attention extractor at every evaluation);
  # zoo_configs/maskable_ppo_paper.yml has the paper's MAPF network.
  policy_kwargs:
    net_arch: [128, 128]

dispatch:
  n_timesteps: 30000
  n_envs: 2
  policy: MultiInputPolicy
  # A mild Wait prior (P(dispatch) ~ 0.38 per timestep at the start), so that holding a train back
  # for a few timesteps gets explored; 1/2 per timestep never waits long enough for an opposing train.
  action_prior: [0.0, 0.5]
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
  learning_rate: 3.0e-4
  ent_coef: 0.01
  eval_freq: 5000
  checkpoint_freq: 5000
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
  env_kwargs: {reward: {arrival: 2.0}}
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 1.0
  gae_lambda: 0.95
  learning_rate: 1.0e-3
  ent_coef: 0.03
  eval_freq: 10000
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch: [256, 128]
