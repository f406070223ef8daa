view: warm_start
section:
  learn:
  - routing
  drivers:
    dispatch: greedy
  expert: rescheduler
  decision_set: signals
  shield: true
  mapf_layout: plan
  levels:
  - 3
  episodes_per_level: 80
  iterations: 1
  beta:
  - 1.0
  only_arrived: false
  seed_start: 50000
  networks:
    routing:
      policy: MlpPolicy
      policy_kwargs:
        net_arch:
        - 256
        - 256
  bc:
    epochs: 30
    batch_size: 256
    learning_rate: 0.001
    val_fraction: 0.1
    patience: 4
    class_weight: none
  validation:
    levels:
    - 3
    seeds: 10
