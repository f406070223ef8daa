args:
  algo: maskable_ppo
  view: dispatch
  level: 1
  timesteps: 60000
  partner: results/routing_level1/best_model.zip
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
  n_timesteps: 30000
  n_envs: 2
  policy: MultiInputPolicy
  action_prior:
  - 0.5
  - 0.0
  env_kwargs:
    reward:
      arrival: 2.0
  n_steps: 512
  batch_size: 128
  n_epochs: 5
  gamma: 1.0
  gae_lambda: 1.0
  learning_rate: 0.0001
  target_kl: 0.01
  ent_coef: 0.01
  eval_freq: 10000
  eval_episodes: 20
  checkpoint_freq: 10000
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
