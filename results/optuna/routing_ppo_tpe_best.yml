# Best trial 3 of study 'routing_ppo_tpe': validation success 0.580.
# Paste into a zoo_configs/maskable_ppo.yml section (routing).
routing:
  learning_rate: 0.000534708469791404
  n_steps: 512
  batch_size: 256
  gamma: 0.98
  gae_lambda: 0.9306216650930796
  clip_range: 0.17598748076193466
  ent_coef: 0.0005307250192821715
  n_epochs: 6
  policy_kwargs:
    net_arch:
    - 256
    - 256
