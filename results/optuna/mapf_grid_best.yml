# Best trial 0 of study 'mapf_grid': validation success 0.733.
# Paste into a zoo_configs/bc.yml stage (routing).
routing:
  networks:
    routing:
      policy: MlpPolicy
      policy_kwargs:
        net_arch:
        - 512
        - 512
        activation_fn: relu
