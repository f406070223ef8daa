config:
  judge: results/judge/greedy_advantage/best.judge
  router: greedy
  levels:
  - '0'
  - '1'
  - '2'
  - '3'
  - '4'
  validation_seeds: 50
  thresholds:
  - 0.0
  - 0.3
  - 0.4
  - 0.5
  - 0.6
  margins:
  - 0.0
  - 0.1
  - 0.2
  - 0.3
  - 1.0
  decision_set: signals
  shield: true
command: python scripts/tune_judge.py --judge results/judge/greedy_advantage/best.judge
  --router greedy --levels 0-4 --shield --validation-seeds 50 --thresholds 0.0 0.3
  0.4 0.5 0.6 --margins 0.0 0.1 0.2 0.3 1.0 --workers 2 --out results/judge_tuning/greedy
  --no-progress
git_revision: 40fe89e
