args:
  algo: maskable_ppo
  view: monolithic
  level: 1
  timesteps: 150000
  partner: null
  seed: 0
  n_envs: 2
  vec_env: dummy
  conf: zoo_configs/maskable_ppo_tree_lstm.yml
  log_root: /tmp/run5/logs
  resume: logs/maskable_ppo/monolithic_2
  eval_seeds: 50
  eval_workers: 1
  device: auto
  no_progress: true
hyperparams:
  n_timesteps: 50000
  n_envs: 2
  policy: MlpPolicy
  action_prior:
  - 0.0
  - 0.0
  - 2.0
  - 0.0
  - 0.0
  env_kwargs:
    reward:
      arrival: 2.0
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 1.0
  gae_lambda: 0.95
  learning_rate: 0.001
  ent_coef: 0.03
  eval_freq: 10000
  checkpoint_freq: 10000
  policy_kwargs:
    features_extractor: tree_lstm
    features_extractor_kwargs:
      hidden_dim: 64
      net_arch:
      - 128
    net_arch:
    - 64
