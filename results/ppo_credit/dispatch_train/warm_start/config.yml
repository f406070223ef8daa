view: warm_start
section:
  learn:
  - dispatch
  drivers:
    routing: greedy
  expert: conflict_aware
  decision_set: signals
  shield: true
  mapf_layout: paper
  levels:
  - 3
  episodes_per_level: 40
  iterations: 1
  beta:
  - 1.0
  only_arrived: false
  seed_start: 50000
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
  validation:
    levels:
    - 3
    seeds: 10
