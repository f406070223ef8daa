# TreeLSTM baseline (Jiang et al. 2022): MaskablePPO on the monolithic view with a child-sum
# TreeLSTM features extractor over the train's depth-2 tree (sb3_flatland/nets/tree_lstm.py).
# Same budget, reward and action prior as the MLP monolithic agent in maskable_ppo.yml, so the two
# rows differ only in the network. Non-algorithm keys: see maskable_ppo.yml.

monolithic:
  n_timesteps: 50000
  n_envs: 2
  policy: MlpPolicy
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
    features_extractor: tree_lstm
    features_extractor_kwargs: {hidden_dim: 64, net_arch: [128]}
    net_arch: [64]
