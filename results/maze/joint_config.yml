view: joint
section:
  learn:
  - dispatch
  - routing
  init:
    dispatch: results/maze/dispatch.zip
    routing: results/maze/routing.zip
  expert: pp_decisions
  decision_set: signals
  mapf_layout: look_through
  levels:
  - 0
  - 1
  - 2
  - 3
  - 4
  episodes_per_level: 12
  iterations: 2
  beta:
  - 0.3
  - 0.2
  only_arrived: false
  bc:
    epochs: 20
    batch_size: 512
    learning_rate: 0.0005
    val_fraction: 0.1
    patience: 3
    class_weight: balanced
    max_class_weight: 3.0
  validation:
    levels:
    - 1
    - 2
    - 3
    - 4
    seeds: 8
    dispatch_guard: true
