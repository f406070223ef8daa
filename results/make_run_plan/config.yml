args:
  algo: maskable_ppo
  view: routing
  level: 3
  timesteps: 40000
  partner: greedy
  decision_set: null
  mapf_layout: plan
  shield: true
  credit: train
  seed: 0
  n_envs: 2
  vec_env: subproc
  eval_freq: 20000
  conf: /tmp/fresh_run/zoo_configs/maskable_ppo.yml
  log_root: /tmp/fresh_run/logs
  resume: null
  init: rescheduler
  eval_seeds: 50
  eval_workers: 2
  device: auto
  torch_threads: 1
  no_progress: false
hyperparams:
  n_timesteps: 40000
  n_envs: 2
  policy: MlpPolicy
  action_prior:
  - 1.0
  - 0.0
  - 0.0
  env_kwargs:
    reward:
      arrival: 2.0
    mapf_layout: look_through
  warm_start:
    episodes: 80
    iterations: 1
    beta:
    - 1.0
    validation_seeds: 10
    bc:
      epochs: 30
      batch_size: 256
      learning_rate: 0.001
      val_fraction: 0.1
      patience: 4
      class_weight: none
  critic_warmup: 10000
  n_steps: 1024
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-05
  ent_coef: 0.0
  clip_range: 0.1
  target_kl: 0.01
  eval_freq: 10000
  eval_episodes: 20
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch:
    - 256
    - 256
