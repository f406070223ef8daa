args:
  algo: maskable_ppo
  view: monolithic
  level: 1
  timesteps: 50000
  partner: null
  seed: 0
  n_envs: 2
  vec_env: dummy
  conf: /tmp/monoclone/zoo_configs/maskable_ppo.yml
  log_root: /tmp/monoclone/logs
  resume: null
  eval_seeds: 50
  eval_workers: 1
  device: auto
  no_progress: true
hyperparams:
  n_timesteps: 50000
  n_envs: 2
  policy: MlpPolicy
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.01
  eval_freq: 10000
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch:
    - 256
    - 128
