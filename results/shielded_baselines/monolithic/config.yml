args:
  algo: maskable_ppo
  view: monolithic
  level: 1
  timesteps: 150000
  partner: null
  decision_set: null
  shield: true
  credit: train
  seed: 0
  n_envs: 2
  vec_env: dummy
  eval_freq: null
  conf: /work/main/zoo_configs/maskable_ppo.yml
  log_root: logs/shielded_baselines
  resume: null
  init: null
  eval_seeds: 50
  eval_workers: 1
  device: auto
  torch_threads: 1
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
      credit: train
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 1.0
  gae_lambda: 0.95
  learning_rate: lin_1.0e-3
  ent_coef: 0.03
  eval_freq: 10000
  eval_episodes: 20
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch:
    - 256
    - 128
