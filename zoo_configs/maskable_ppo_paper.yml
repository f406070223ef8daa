# Paper-sized networks (Maze-Flatland: MAPF 53->512, 16-head attention, 1536 -> 3 dense layers, ReLU;
# MADS 128-wide, Tanh) for long runs, e.g. on a GPU machine. Same layout as maskable_ppo.yml.
# Non-algorithm keys: n_timesteps, n_envs, policy, env_kwargs, eval_freq, checkpoint_freq.
# policy_kwargs.features_extractor names an extractor of sb3_flatland.nets (mads, mapf) or flatten.

routing:
  n_timesteps: 1000000
  n_envs: 8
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
  policy_kwargs:
    features_extractor: mapf
    features_extractor_kwargs: {embed_dim: 512, n_heads: 16, net_arch: [512, 256, 128], activation: relu}
    net_arch: []

dispatch:
  n_timesteps: 20000
  n_envs: 2
  policy: MultiInputPolicy
  n_steps: 512
  batch_size: 128
  n_epochs: 5
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.01
  eval_freq: 5000
  checkpoint_freq: 5000
  policy_kwargs:
    features_extractor: mads
    features_extractor_kwargs: {embed_dim: 128, net_arch: [256, 128], activation: tanh}
    net_arch: []

monolithic:
  n_timesteps: 50000
  n_envs: 2
  policy: MlpPolicy
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.01
  eval_freq: 10000
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch: [256, 128]
