recipe: paper
stages:
- - paper_mapf_small
  - learn:
    - routing
    drivers:
      dispatch: conflict_aware
    expert: mcts(8,16,0.95):student
    mapf_layout: paper
    levels:
    - n_trains: 4
      width: 25
      height: 25
      n_cities: 2
      malfunction_interval: 0
    episodes_per_level: 10
    iterations: 2
    beta:
    - 1.0
    networks:
      routing:
        policy: MlpPolicy
        policy_kwargs:
          net_arch:
          - 512
          - 512
          activation_fn: relu
    bc:
      epochs: 30
      batch_size: 256
      learning_rate: 0.001
      val_fraction: 0.1
      patience: 4
      class_weight: none
    validation:
      levels:
      - n_trains: 4
        width: 25
        height: 25
        n_cities: 2
        malfunction_interval: 0
      seeds: 10
    until: 0.8
- - paper_mapf_medium
  - learn:
    - routing
    init:
      routing: '@paper_mapf_small'
    drivers:
      dispatch: conflict_aware
    expert: mcts(8,16,0.95):student
    mapf_layout: paper
    levels:
    - 0
    episodes_per_level: 8
    iterations: 2
    beta:
    - 1.0
    bc:
      epochs: 20
      batch_size: 256
      learning_rate: 0.0005
      val_fraction: 0.1
      patience: 4
      class_weight: none
    validation:
      levels:
      - 0
      seeds: 10
    until: 0.7
- - paper_mapf_target
  - learn:
    - routing
    init:
      routing: '@paper_mapf_medium'
    drivers:
      dispatch: conflict_aware
    expert: mcts(8,16,0.95):student
    mapf_layout: paper
    levels:
    - n_trains: 15
      width: 30
      height: 30
      n_cities: 3
      malfunction_interval: 1800
    episodes_per_level: 6
    iterations: 3
    beta:
    - 1.0
    bc:
      epochs: 20
      batch_size: 256
      learning_rate: 0.0005
      val_fraction: 0.1
      patience: 4
      class_weight: none
    validation:
      levels:
      - n_trains: 15
        width: 30
        height: 30
        n_cities: 3
        malfunction_interval: 1800
      seeds: 10
    until: 0.5
- - paper_mads_bc
  - learn:
    - dispatch
    drivers:
      routing: '@paper_mapf_target'
    expert: conflict_aware
    mapf_layout: paper
    levels:
    - 1
    - 2
    - 3
    episodes_per_level: 6
    iterations: 1
    beta:
    - 1.0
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
      epochs: 30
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
      seeds: 6
- - paper_mads_mcts
  - learn:
    - dispatch
    init:
      dispatch: '@paper_mads_bc'
    drivers:
      routing: '@paper_mapf_target'
    expert: mcts(8,16,0.95):student
    mapf_layout: paper
    levels:
    - 1
    - 2
    episodes_per_level: 4
    iterations: 2
    beta:
    - 1.0
    bc:
      epochs: 15
      batch_size: 256
      learning_rate: 0.0005
      val_fraction: 0.1
      patience: 3
      class_weight: none
    validation:
      levels:
      - 1
      - 2
      - 3
      - 4
      seeds: 6
