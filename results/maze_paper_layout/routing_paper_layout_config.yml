view: routing_paper_layout
section:
  learn:
  - routing
  drivers:
    dispatch: expert
  expert: pp_decisions
  decision_set: signals
  mapf_layout: paper
  levels:
  - 0
  - 1
  - 2
  - 3
  - 4
  episodes_per_level: 12
  iterations: 6
  beta:
  - 1.0
  - 0.5
  - 0.3
  - 0.2
  - 0.1
  - 0.0
  only_arrived: false
  networks:
    routing:
      policy: MlpPolicy
      policy_kwargs:
        net_arch:
        - 256
        - 256
  bc:
    epochs: 30
    batch_size: 512
    learning_rate: 0.001
    val_fraction: 0.1
    patience: 4
    class_weight: balanced
    max_class_weight: 3.0
  validation:
    levels:
    - 1
    - 2
    - 3
    - 4
    seeds: 8
