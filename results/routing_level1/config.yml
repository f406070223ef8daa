args:
  algo: maskable_ppo
  view: routing
  level: 1
  timesteps: 50000
  partner: greedy
  seed: 0
  n_envs: 2
  vec_env: dummy
  conf: /tmp/trainclone/zoo_configs/maskable_ppo.yml
  log_root: /tmp/trainclone/logs
  resume: null
  eval_seeds: 50
  eval_workers: 2
  device: auto
  no_progress: true
hyperparams:
  n_timesteps: 50000
  n_envs: 2
  policy: MlpPolicy
  action_prior:
  - 1.0
  - 0.0
  - 0.0
  env_kwargs:
    reward:
      arrival: 2.0
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.001
  ent_coef: 0.005
  clip_range: 0.2
  eval_freq: 10000
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch:
    - 128
    - 128
