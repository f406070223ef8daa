# Best cell (relu, 128) of study 'mads_grid': validation success 0.332 (mean of 3 trial(s)).
# Paste into a zoo_configs/bc.yml stage (dispatch).
dispatch:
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
          activation: relu
        net_arch:
        - 64
