config:
  router: greedy
  levels:
  - '0'
  - '1'
  - '2'
  - '3'
  - '4'
  rounds: 3
  episodes: 40
  explore: 0.1
  validation_seeds: 10
  thresholds:
  - 0.5
  margins:
  - 0.05
  - 0.1
  - 0.15
  - 0.2
  - 0.3
  hidden:
  - 64
  - 64
  epochs: 30
  lr: 0.001
  seed: 0
  decision_set: signals
  shield: true
  label: advantage
  samples: 40
command: python scripts/train_judge.py --router greedy --levels 0-4 --shield --label
  advantage --samples 40 --rounds 3 --episodes 40 --validation-seeds 10 --thresholds
  0.5 --margins 0.05 0.1 0.15 0.2 0.3 --workers 2 --out /work/main/logs/judge/greedy_advantage_2
  --no-progress
git_revision: bca81d7
