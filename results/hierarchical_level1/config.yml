args:
  algo: maskable_ppo
  view: dispatch
  level: 1
  timesteps: 60000
  partner: results/routing_level1/best_model.zip
  seed: 0
  n_envs: 2
  vec_env: dummy
  conf: /tmp/run6/zoo_configs/maskable_ppo.yml
  log_root: /tmp/run7/logs
  resume: logs/maskable_ppo/dispatch_1
  eval_seeds: 50
  eval_workers: 1
  device: auto
  no_progress: true
hyperparams:
  n_timesteps: 30000
  n_envs: 2
  policy: MultiInputPolicy
  action_prior:
  - 0.0
  - 0.5
  env_kwargs:
    reward:
      arrival: 2.0
  n_steps: 512
  batch_size: 128
  n_epochs: 5
  gamma: 1.0
  gae_lambda: 1.0
  learning_rate: 0.0003
  ent_coef: 0.01
  eval_freq: 5000
  checkpoint_freq: 5000
  policy_kwargs:
    features_extractor: mads
    features_extractor_kwargs:
      embed_dim: 64
      net_arch:
      - 128
      - 64
      activation: tanh
    net_arch:
    - 64
