args:
  algo: maskable_ppo
  view: monolithic
  level: 1
  timesteps: 120000
  partner: null
  decision_set: null
  seed: 0
  n_envs: 2
  vec_env: dummy
  conf: /tmp/exp/mono_lin.yml
  log_root: /tmp/exp/nc_mono_lin
  resume: null
  init: null
  eval_seeds: 50
  eval_workers: 2
  device: auto
  no_progress: true
hyperparams:
  action_prior:
  - 0.0
  - 0.0
  - 2.0
  - 0.0
  - 0.0
  batch_size: 256
  checkpoint_freq: 10000
  ent_coef: 0.03
  env_kwargs:
    reward:
      arrival: 2.0
  eval_episodes: 20
  eval_freq: 10000
  gae_lambda: 0.95
  gamma: 1.0
  learning_rate: lin_1.0e-3
  n_envs: 2
  n_epochs: 10
  n_steps: 1024
  n_timesteps: 50000
  policy: MlpPolicy
  policy_kwargs:
    net_arch:
    - 256
    - 128
