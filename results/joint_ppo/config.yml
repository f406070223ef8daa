args:
  algo: maskable_ppo
  view: timestep
  level: 2
  timesteps: 20000
  partner: null
  decision_set: null
  seed: 0
  n_envs: 2
  vec_env: dummy
  conf: /tmp/wt_gate2/zoo_configs/maskable_ppo.yml
  log_root: logs/ppo_joint
  resume: null
  init: logs/probe/bc/joint_edges_recovering_1/timestep.zip
  eval_seeds: 50
  eval_workers: 2
  device: auto
  torch_threads: 1
  no_progress: true
hyperparams:
  n_timesteps: 20000
  n_envs: 2
  policy: JointPolicy
  env_kwargs:
    reward:
      arrival: 2.0
    mapf_layout: look_through
    n_slots: 50
  critic_warmup: 4000
  n_steps: 512
  batch_size: 64
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-05
  ent_coef: 0.0
  clip_range: 0.1
  target_kl: 0.01
  eval_freq: 5000
  eval_episodes: 20
  checkpoint_freq: 5000
  policy_kwargs:
    embed_dim: 64
    n_heads: 4
    n_rounds: 2
    use_edges: true
