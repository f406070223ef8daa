# The decision gate of the joint student (results/joint_probe.md, scripts/joint_probe.py): every arm learns both
# layers from the same data budget (levels 2 and 3, 8 episodes of each per iteration, 3 DAgger iterations:
# 48 episodes), labelled by the recovering expert (pp_decisions) or the one before the repair
# (pp_decisions_full_replan), and validated on the seeds 900-909 of both levels. Every arm runs through
# scripts/train_bc.py --conf zoo_configs/joint_probe.yml --view SECTION: arm (a), today's per-train networks, in the
# sections per_train_*, the joint arms in the sections joint_*. A joint node holds the per-train router's whole
# observation (its three MAPF rows, 165 node features).

per_train_recovering: &per_train
  learn: [dispatch, routing]
  expert: pp_decisions
  decision_set: signals
  mapf_layout: look_through
  levels: [2, 3]
  episodes_per_level: 8
  iterations: 3
  beta: [1.0, 0.5, 0.3]
  only_arrived: false
  seed_start: 20000
  networks:
    routing: {policy: MlpPolicy, policy_kwargs: {net_arch: [256, 256]}}
    dispatch:
      policy: MultiInputPolicy
      policy_kwargs:
        features_extractor: mads
        features_extractor_kwargs: {embed_dim: 64, net_arch: [128, 64], activation: tanh}
        net_arch: [64]
  bc: {epochs: 30, batch_size: 512, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: balanced,
       max_class_weight: 3.0}
  validation: {levels: [2, 3], seeds: 10}

per_train_full_replan:
  <<: *per_train
  expert: pp_decisions_full_replan

# Arm (c): the joint network with the conflict-graph edges. Arm (b): the same without edges (attention over all
# trains). One row per timestep; the rest as in arm (a).
joint_edges_recovering: &joint
  learn: [timestep]
  expert: pp_decisions
  decision_set: signals
  mapf_layout: look_through
  levels: [2, 3]
  episodes_per_level: 8
  iterations: 3
  beta: [1.0, 0.5, 0.3]
  seed_start: 20000
  networks:
    timestep: {policy: JointPolicy, policy_kwargs: {embed_dim: 64, n_heads: 4, n_rounds: 2, use_edges: true, n_slots: 50}}
  bc: {epochs: 30, batch_size: 32, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: balanced,
       max_class_weight: 3.0}
  validation: {levels: [2, 3], seeds: 10}

joint_edges_full_replan:
  <<: *joint
  expert: pp_decisions_full_replan

joint_noedges_recovering: &joint_noedges
  <<: *joint
  networks:
    timestep: {policy: JointPolicy, policy_kwargs: {embed_dim: 64, n_heads: 4, n_rounds: 2, use_edges: false, n_slots: 50}}

joint_noedges_full_replan:
  <<: *joint_noedges
  expert: pp_decisions_full_replan

# A smoke-sized joint stage for the tests and a first look (level 1, two episodes).
joint_smoke:
  <<: *joint
  levels: [1]
  episodes_per_level: 2
  iterations: 2
  beta: [1.0, 0.5]
  networks:
    timestep: {policy: JointPolicy, policy_kwargs: {embed_dim: 16, n_heads: 2, n_rounds: 1, n_slots: 10}}
  bc: {epochs: 2, batch_size: 32}
  validation: {levels: [1], seeds: 2}

# After the gate: the joint arm with the dispatch layer's class-weight cap (10, as the per-train dispatch stage;
# the cap of 3 left the clone's Dispatch recall at 0.56) and more patience (the validation split is 2 episodes).
joint_edges_recovering_w10:
  <<: *joint
  bc: {epochs: 40, batch_size: 32, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 8, class_weight: balanced,
       max_class_weight: 10.0}

# Three times the data (24 episodes per level and iteration, 144 in all): does the joint arm close on the per-train one
# when the data grows?
per_train_recovering_x3:
  <<: *per_train
  episodes_per_level: 24

joint_edges_recovering_x3:
  <<: *joint
  episodes_per_level: 24

# Nine times the data of the gate, cloning only (72 expert-driven episodes per level, no DAgger iteration): how each
# student's clone grows with data (the joint clone's first iteration gained most from 3x data).
per_train_recovering_x9:
  <<: *per_train
  episodes_per_level: 72
  iterations: 1
  beta: [1.0]

joint_edges_recovering_x9:
  <<: *joint
  episodes_per_level: 72
  iterations: 1
  beta: [1.0]
