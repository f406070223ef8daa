view: maze_mcts
section:
  learn:
  - dispatch
  - routing
  init:
    dispatch: results/maze/dispatch.zip
    routing: results/maze/routing.zip
  expert: mcts(4,10,0.9):student
  decision_set: signals
  mapf_layout: look_through
  dispatch_guard: true
  levels:
  - 1
  - 2
  - 3
  episodes_per_level: 8
  iterations: 4
  beta:
  - 1.0
  only_arrived: false
  bc:
    epochs: 10
    batch_size: 512
    learning_rate: 0.0002
    val_fraction: 0.1
    patience: 3
    class_weight: none
  validation:
    levels:
    - 1
    - 2
    - 3
    - 4
    seeds: 8
    dispatch_guard: true
