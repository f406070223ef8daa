view: dispatch
section:
  learn:
  - dispatch
  drivers:
    routing: results/maze/routing.zip
  expert: pp_decisions
  decision_set: signals
  levels:
  - 0
  - 1
  - 2
  - 3
  - 4
  episodes_per_level: 10
  iterations: 3
  beta:
  - 1.0
  - 0.5
  - 0.3
  only_arrived: false
  networks:
    dispatch:
      policy: MultiInputPolicy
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
  bc:
    epochs: 40
    batch_size: 256
    learning_rate: 0.001
    val_fraction: 0.1
    patience: 4
    class_weight: balanced
  validation:
    levels:
    - 1
    - 2
    - 3
    - 4
    seeds: 8
    dispatch_guard: true
