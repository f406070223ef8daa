# Behavioural cloning + DAgger of an expert (scripts/train_bc.py), rl-zoo3 layout: one section per stage,
# picked with --view. The stages build on each other, in this order:
#   routing   MAPF first: the expert dispatches, the student routes;
#   dispatch  MADS with the frozen MAPF (--driver routing=PATH) as router;
#   joint     one more DAgger round with both learned layers driving (--init dispatch=PATH --init routing=PATH).
# routing_paper_layout is the routing stage with the paper's MAPF layout, to measure the look_through layout.
#
# Keys of a section:
#   learn               layers trained here (dispatch, routing)
#   drivers             who carries out each other layer: expert, a partner name (greedy, conflict_aware, ...)
#                       or a trained model path
#   init                starting models of learned layers (default: fresh networks, first iteration pure expert)
#   expert              labels every recorded decision: pp_decisions, conflict_aware, greedy, or MCTS:
#                       mcts(SIMS,DEPTH[,CONFIDENT]):SPEC, SPEC 'student' for the current students (see below)
#   decision_set        the simulator's decision set (signals, the default; decision_points is the paper's)
#   shield              run collection and validation under the shield (sim/shield.py; default false)
#   levels              training levels, mixed: every iteration collects episodes_per_level episodes of each;
#                       a level is an id (0-4) or a mapping of Level fields ({n_trains: 15, width: 30, ...})
#   iterations, beta    DAgger iterations and the expert share of each (the last value repeats); with no init,
#                       iteration 0 has no student yet and the expert drives (plain behavioural cloning)
#   only_arrived        keep only decisions of trains that reached their target (the paper's filter)
#   seed_start          training level seeds: seed_start + 1000 * iteration + episode (>= 1000: never a
#                       test seed 0-49 or a validation seed 900+)
#   networks            per layer: policy and policy_kwargs, as in zoo_configs/maskable_ppo.yml
#   bc                  sb3_flatland.training.bc.BCConfig: epochs, batch_size, learning_rate, val_fraction,
#                       patience, class_weight (balanced | none), max_class_weight, seed
#   dispatch_guard      every dispatch answer during collection runs within the conflict-aware guard
#                       (sb3_flatland/controllers/guarded.py); default false
#   until               end the stage at its first iteration whose validation success exceeds this
#   validation          levels and number of seeds (900, 901, ...) of the per-iteration success curve, and
#                       dispatch_guard: whether the validated (and so the shipped) dispatcher runs within the guard
#                       (default: as in collection)
#
# The guard is off during collection: the expert's plans assume its own departures, and a guard that holds
# back a train the plan dispatches leaves the other trains waiting for it (pp_decisions within the guard:
# 0.17 success on the validation seeds of levels 1-4, against 0.90 without: results/guard_expert.md). The learned dispatcher is
# validated and shipped within it.

routing:
  learn: [routing]
  drivers: {dispatch: expert}
  expert: pp_decisions
  decision_set: signals
  # The MAPF layout that also shows, at a holding decision, the track beyond the junction it protects.
  mapf_layout: look_through
  levels: [0, 1, 2, 3, 4]
  episodes_per_level: 12
  iterations: 6
  beta: [1.0, 0.5, 0.3, 0.2, 0.1, 0.0]
  only_arrived: false
  networks:
    routing: {policy: MlpPolicy, policy_kwargs: {net_arch: [256, 256]}}
  # Balanced weights capped at 3: uncapped (10) the clone stops at 12% of the expert's Planned answers.
  bc: {epochs: 30, batch_size: 512, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: balanced,
       max_class_weight: 3.0}
  validation: {levels: [1, 2, 3, 4], seeds: 8}

dispatch:
  learn: [dispatch]
  drivers: {routing: sb3_flatland/models/maze_routing.zip}   # the frozen MAPF; override with --driver routing=PATH
  expert: pp_decisions
  decision_set: signals
  levels: [0, 1, 2, 3, 4]
  episodes_per_level: 10
  iterations: 3
  beta: [1.0, 0.5, 0.3]
  only_arrived: false
  networks:
    dispatch:
      policy: MultiInputPolicy
      policy_kwargs:
        features_extractor: mads
        features_extractor_kwargs: {embed_dim: 64, net_arch: [128, 64], activation: tanh}
        net_arch: [64]
  bc: {epochs: 40, batch_size: 256, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: balanced}
  validation: {levels: [1, 2, 3, 4], seeds: 8, dispatch_guard: true}

joint:
  learn: [dispatch, routing]
  init: {dispatch: sb3_flatland/models/maze_dispatch.zip, routing: sb3_flatland/models/maze_routing.zip}
  expert: pp_decisions
  decision_set: signals
  mapf_layout: look_through
  levels: [0, 1, 2, 3, 4]
  episodes_per_level: 12
  iterations: 2
  beta: [0.3, 0.2]
  only_arrived: false
  bc: {epochs: 20, batch_size: 512, learning_rate: 5.0e-4, val_fraction: 0.1, patience: 3, class_weight: balanced,
       max_class_weight: 3.0}
  validation: {levels: [1, 2, 3, 4], seeds: 8, dispatch_guard: true}

# The routing stage with the paper's MAPF layout: the with/without measurement of look_through.
routing_paper_layout:
  learn: [routing]
  drivers: {dispatch: expert}
  expert: pp_decisions
  decision_set: signals
  mapf_layout: paper
  levels: [0, 1, 2, 3, 4]
  episodes_per_level: 12
  iterations: 6
  beta: [1.0, 0.5, 0.3, 0.2, 0.1, 0.0]
  only_arrived: false
  networks:
    routing: {policy: MlpPolicy, policy_kwargs: {net_arch: [256, 256]}}
  bc: {epochs: 30, batch_size: 512, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: balanced,
       max_class_weight: 3.0}
  validation: {levels: [1, 2, 3, 4], seeds: 8}

# The decision gate's DAgger arm (results/learned_gate.md): the expert's routing cloned behind the greedy dispatcher
# within the shield at level 3, the student's own states relabelled by the expert for ten iterations. make run's
# warm start (zoo_configs/maskable_ppo.yml: 3 iterations, beta 1 / 0.3 / 0) validated at 0.18 / 0.29 / 0.48 and was
# still rising when it stopped (results/ppo_credit/dagger/warm_start/curve.md).
routing_shield:
  learn: [routing]
  drivers: {dispatch: greedy}
  expert: pp_decisions
  decision_set: signals
  shield: true
  mapf_layout: look_through
  levels: [3]
  episodes_per_level: 30
  iterations: 10
  beta: [1.0, 0.3, 0.0]
  only_arrived: false
  seed_start: 50000
  networks:
    routing: {policy: MlpPolicy, policy_kwargs: {net_arch: [256, 256]}}
  bc: {epochs: 30, batch_size: 256, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: none}
  validation: {levels: [3], seeds: 20}

# ---------------------------------------------------------------------------------------------------------------
# MCTS/BC (the MCTS issue). Expert mcts(SIMS,DEPTH[,CONFIDENT]):student searches with the current students as
# priors and roll-out policy (before a layer's first clone: uniform priors, greedy routing / conflict-aware
# dispatching roll-outs); beta 1: the search drives what it labels, as in the paper. CONFIDENT skips the search
# where the student's top prior reaches it (budgets sized for a 2-core CPU machine).

# Refinement of the shipped imitation agent: MCTS over the maze policies (within the dispatch guard) labels
# both layers at levels 1-2 (level-3 episodes of the search did not fit our 2-core budget), warm-started cloning; kept only if
# it beats the shipped models on the validation seeds.
maze_mcts:
  learn: [dispatch, routing]
  init: {dispatch: sb3_flatland/models/maze_dispatch.zip, routing: sb3_flatland/models/maze_routing.zip}
  expert: mcts(4,10,0.9):student
  decision_set: signals
  mapf_layout: look_through
  dispatch_guard: true
  levels: [1, 2]
  episodes_per_level: 4
  iterations: 2
  beta: [1.0]
  only_arrived: false
  bc: {epochs: 10, batch_size: 512, learning_rate: 2.0e-4, val_fraction: 0.1, patience: 3, class_weight: none}
  validation: {levels: [1, 2, 3, 4], seeds: 8, dispatch_guard: true}

# The same refinement once the search replays its repeated timesteps (the search-speed issue): levels 1-3, 4
# iterations of 8 episodes per level (trained as section maze_mcts at c4119dd).
maze_mcts_l13:
  learn: [dispatch, routing]
  init: {dispatch: sb3_flatland/models/maze_dispatch.zip, routing: sb3_flatland/models/maze_routing.zip}
  expert: mcts(4,10,0.9):student
  decision_set: signals
  mapf_layout: look_through
  dispatch_guard: true
  levels: [1, 2, 3]
  episodes_per_level: 8
  iterations: 4
  beta: [1.0]
  only_arrived: false
  bc: {epochs: 10, batch_size: 512, learning_rate: 2.0e-4, val_fraction: 0.1, patience: 3, class_weight: none}
  validation: {levels: [1, 2, 3, 4], seeds: 8, dispatch_guard: true}

# The paper's recipe (--recipe paper): MAPF by MCTS/BC over a curriculum of growing maps and train counts until
# success > 50% at 15 trains on 30x30 with 3 cities (or its iterations are spent), then frozen; MADS initialised by
# BC on conflict-aware dispatching at 10, 20 and 50 trains (levels 1-3), then MCTS/BC refinement with the frozen
# MAPF. As in the paper there is no dispatch guard.
recipes:
  paper: [paper_mapf_small, paper_mapf_medium, paper_mapf_target, paper_mads_bc, paper_mads_mcts]

paper_mapf_small:
  learn: [routing]
  drivers: {dispatch: conflict_aware}
  expert: mcts(8,16,0.95):student
  mapf_layout: paper
  levels: [{n_trains: 4, width: 25, height: 25, n_cities: 2, malfunction_interval: 0}]
  episodes_per_level: 10
  iterations: 2
  beta: [1.0]
  networks:
    routing: {policy: MlpPolicy, policy_kwargs: {net_arch: [512, 512], activation_fn: relu}}
  bc: {epochs: 30, batch_size: 256, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: none}
  validation: {levels: [{n_trains: 4, width: 25, height: 25, n_cities: 2, malfunction_interval: 0}], seeds: 10}
  until: 0.8

paper_mapf_medium:
  learn: [routing]
  init: {routing: "@paper_mapf_small"}
  drivers: {dispatch: conflict_aware}
  expert: mcts(8,16,0.95):student
  mapf_layout: paper
  levels: [0]
  episodes_per_level: 8
  iterations: 2
  beta: [1.0]
  bc: {epochs: 20, batch_size: 256, learning_rate: 5.0e-4, val_fraction: 0.1, patience: 4, class_weight: none}
  validation: {levels: [0], seeds: 10}
  until: 0.7

paper_mapf_target:
  learn: [routing]
  init: {routing: "@paper_mapf_medium"}
  drivers: {dispatch: conflict_aware}
  expert: mcts(8,16,0.95):student
  mapf_layout: paper
  levels: [{n_trains: 15, width: 30, height: 30, n_cities: 3, malfunction_interval: 1800}]
  episodes_per_level: 6
  iterations: 3
  beta: [1.0]
  bc: {epochs: 20, batch_size: 256, learning_rate: 5.0e-4, val_fraction: 0.1, patience: 4, class_weight: none}
  validation: {levels: [{n_trains: 15, width: 30, height: 30, n_cities: 3, malfunction_interval: 1800}], seeds: 10}
  until: 0.5

paper_mads_bc:
  learn: [dispatch]
  drivers: {routing: "@paper_mapf_target"}
  expert: conflict_aware
  mapf_layout: paper
  levels: [1, 2, 3]
  episodes_per_level: 6
  iterations: 1
  beta: [1.0]
  networks:
    dispatch:
      policy: MultiInputPolicy
      policy_kwargs:
        features_extractor: mads
        features_extractor_kwargs: {embed_dim: 64, net_arch: [128, 64], activation: tanh}
        net_arch: [64]
  bc: {epochs: 30, batch_size: 256, learning_rate: 1.0e-3, val_fraction: 0.1, patience: 4, class_weight: balanced}
  validation: {levels: [1, 2, 3, 4], seeds: 6}

paper_mads_mcts:
  learn: [dispatch]
  init: {dispatch: "@paper_mads_bc"}
  drivers: {routing: "@paper_mapf_target"}
  expert: mcts(8,16,0.95):student
  mapf_layout: paper
  levels: [1, 2]
  episodes_per_level: 4
  iterations: 2
  beta: [1.0]
  bc: {epochs: 15, batch_size: 256, learning_rate: 5.0e-4, val_fraction: 0.1, patience: 3, class_weight: none}
  validation: {levels: [1, 2, 3, 4], seeds: 6}
