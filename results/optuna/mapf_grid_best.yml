# Best cell (relu, 128) of study 'mapf_grid': validation success 0.408 (mean of 3 trial(s)).
# Paste into a zoo_configs/bc.yml stage (routing).
routing:
  networks:
    routing:
      policy: MlpPolicy
      policy_kwargs:
        net_arch:
        - 128
        - 128
        activation_fn: relu
