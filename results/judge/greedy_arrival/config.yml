config:
  router: greedy
  levels:
  - '0'
  - '1'
  - '2'
  - '3'
  - '4'
  rounds: 1
  episodes: 40
  explore: 0.02
  validation_seeds: 10
  thresholds:
  - 0.4
  - 0.5
  - 0.6
  margins:
  - 0.0
  - 0.2
  hidden:
  - 64
  - 64
  epochs: 30
  lr: 0.001
  seed: 0
  decision_set: signals
  shield: true
  label: arrival
  samples: 20
command: python scripts/train_judge.py --router greedy --levels 0-4 --shield --label
  arrival --explore 0.02 --rounds 1 --episodes 40 --validation-seeds 10 --thresholds
  0.4 0.5 0.6 --margins 0 0.2 --workers 2 --out logs/judge/greedy_arrival_1 --no-progress
git_revision: b72d89e
