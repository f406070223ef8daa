# Two entry points: `make run` (set up, then the main job) and `make test` (set up, then the test suite).
# Both create .venv and install on first use; later runs reuse it.
# The targets run scripts/NAME.py, shims of sb3_flatland/commands/NAME.py (the editable install also puts them on PATH
# as .venv/bin/sb3-flatland-NAME); the install is redone when setup.cfg (its entry points among them) changes.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.install-stamp

.PHONY: run test test-fast mutation setup clean bench baselines tables maze maze_paper shielded_baselines judge mcts joint_probe rllib

$(STAMP): setup.cfg pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# CPU build of PyTorch (a plain `torch` may pull a multi-GB CUDA build); any torch>=2.3 works.
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev,ray]"
	touch $(STAMP)

setup: $(STAMP)

# The main job: train a routing agent on level 3 behind the greedy dispatcher under the shield, reading the plan of
# the rescheduler run beside it (the MAPF plan layout: clone the rescheduler's routing, then fine-tune it with
# MaskablePPO on per-train credit; under 10 min on 2 cores) and print it, the clone it started from and greedy routing
# on the 50 test seeds. Level 3: there greedy routing leaves a third of the trains stuck on the map (docs/results.md).
run: $(STAMP)
	$(PY) scripts/train_sb3.py --algo maskable_ppo --view routing --level 3 --partner greedy --init rescheduler \
	  --mapf-layout plan --shield --credit train --timesteps 40000 --eval-freq 20000 --vec-env subproc

# The baseline table of results/baselines.md, quickly: greedy and Deadlock Avoidance on level 0.
baselines: $(STAMP)
	$(PY) scripts/evaluate.py --controller greedy dla --levels 0 --seeds 10 --out logs/quickstart/level0

# Every results table: the evaluations behind results/*.md (resumable: episodes already in the
# committed CSVs are skipped, so this only rebuilds the tables; delete a CSV to re-measure it), the
# decision sets compared (results/decision_sets.md), all methods side by side in
# results/comparison.md and results/comparison.png, and the validation curves of the trained agents
# in results/training_curves.{png,md}.
LEARNED := results/routing_level1/best_model.zip
REFINED := guarded:results/maze_mcts/dispatch.zip+results/maze_mcts/routing.zip
REFINED_L13 := guarded:results/maze_mcts_l13/dispatch.zip+results/maze_mcts_l13/routing.zip
RECIPE := results/paper_recipe/dispatch.zip+results/paper_recipe/routing.zip
MCTS_ONLINE := "mcts(2,10,0.9):maze_paper" "mcts(4,10,0.9):maze_paper"
DISPATCHER := results/hierarchical_level1/best_model.zip
tables: $(STAMP)
	$(PY) scripts/evaluate.py --controller greedy conflict_aware dla --levels 0-4 --seeds 50 --workers 2 --out results/baselines --no-progress
	# The shield (sim/shield.py): the heuristics, the planner and random under it, random without it (compared below,
	# beside the unshielded baselines and planner).
	$(PY) scripts/evaluate.py --controller greedy conflict_aware random pp_decisions --shield --levels 0-4 --seeds 50 --workers 2 --out results/shield --no-progress
	$(PY) scripts/evaluate.py --controller random --levels 0-4 --seeds 50 --workers 2 --out results/shield --no-progress
	$(PY) scripts/evaluate.py --controller pp --levels 0-4 --seeds 50 --workers 2 --out results/pp --no-progress
	# pp's plans carried out through decisions, under every decision set (the default, signals, last: its table is OUT.md).
	for set in decision_points single_signals every_cell signals; do \
	  $(PY) scripts/evaluate.py --controller pp_decisions --decision-set $$set --levels 0-4 --seeds 50 --workers 2 --out results/pp_decisions --no-progress || exit 1; \
	done
	$(PY) scripts/compare.py --records results/pp.csv results/pp_decisions.csv \
	  --controllers pp pp_decisions pp_decisions@single_signals pp_decisions@decision_points pp_decisions@every_cell \
	  --metrics success_rate deadlock_rate cancelled_rate n_decisions \
	  --label "pp=pp (Flatland-level actions)" --label "pp_decisions=pp_decisions, signals (default)" \
	  --label "pp_decisions@single_signals=pp_decisions, single_signals" \
	  --label "pp_decisions@decision_points=pp_decisions, decision_points (paper)" \
	  --label "pp_decisions@every_cell=pp_decisions, every_cell" --out results/decision_sets
	$(PY) scripts/compare.py --records results/baselines.csv results/pp_decisions.csv results/shield.csv \
	  --controllers greedy greedy@shield conflict_aware conflict_aware@shield pp_decisions pp_decisions@shield random random@shield \
	  --metrics success_rate deadlock_rate cancelled_rate stuck_rate n_shield_holds \
	  --label "greedy@shield=greedy, shielded" --label "conflict_aware@shield=conflict-aware + greedy, shielded" \
	  --label "pp_decisions@shield=pp_decisions, shielded" --label "random@shield=random, shielded" --out results/shield_comparison
	# The shield's section model of one level-2 map (figure and table).
	$(PY) scripts/plot_sections.py --level 2 --seed 0 --out results/sections
	# The learned agents under the paper's decision set (which they were trained under), then under the default (last:
	# its table is OUT.md).
	for set in decision_points signals; do \
	  $(PY) scripts/evaluate.py --controller greedy+$(LEARNED) conflict_aware+$(LEARNED) $(DISPATCHER)+$(LEARNED) \
	    results/monolithic_level1/best_model.zip results/tree_lstm_level1/best_model.zip \
	    --decision-set $$set --levels 0-4 --seeds 50 --workers 2 --out results/learned_baselines --no-progress || exit 1; \
	done
	# The paper's Maze-Flatland agent (make maze_paper) and its parts measured one by one: without the dispatch guard, and the
	# learned router behind the expert's own dispatching within the guard; then the paper's ablation matrix.
	$(PY) scripts/evaluate.py --controller maze_paper $(MODELS)/maze_dispatch.zip+$(MODELS)/maze_routing.zip guarded:pp_decisions+$(MODELS)/maze_routing.zip \
	  guarded:pp_decisions+greedy --levels 0-4 --seeds 50 --workers 2 --out results/maze_agent --no-progress
	$(PY) scripts/ablation.py --workers 2 --out results/ablation --no-progress
	# How the expert survives answers not its own: the repaired expert, the one before the repair, the heuristic.
	$(PY) scripts/expert_robustness.py --controller pp_decisions pp_decisions_full_replan conflict_aware --levels 2-4 \
	  --epsilons 0 0.02 0.05 --by-kind-at 0.02 --seeds 50 --workers 2 --out results/expert_robustness --no-progress
	$(PY) scripts/evaluate.py --controller conflict_aware+pp_decisions conflict_aware+pp_decisions_full_replan conflict_aware \
	  --levels 2-4 --seeds 50 --workers 2 --out results/expert_behind_dispatchers --no-progress
	# The same under the shield: the planner and the heuristic against foreign answers, the planner behind
	# conflict-aware dispatching, and the expert within the dispatch guard.
	$(PY) scripts/expert_robustness.py --controller pp_decisions conflict_aware --shield --levels 2-4 \
	  --epsilons 0 0.02 0.05 --by-kind-at 0.02 --seeds 50 --workers 2 --out results/expert_robustness_shield --no-progress
	$(PY) scripts/evaluate.py --controller conflict_aware+pp_decisions --shield --levels 2-4 --seeds 50 --workers 2 \
	  --out results/expert_behind_dispatchers_shield --no-progress
	$(PY) scripts/evaluate.py --controller guarded:pp_decisions+pp_decisions pp_decisions --shield --levels 1-4 --seeds 8 \
	  --seed-start 900 --workers 2 --out results/guard_expert_shield --no-progress
	# The rescheduler issue: the planner telling the shield what it will do, and the rescheduler (test seeds unless
	# said): unperturbed with and without the shield, taking over after shielded greedy, under foreign answers, at
	# fractional speeds, and on 10 validation seeds of level 4 and the bench's two large networks.
	$(PY) scripts/evaluate.py --controller pp_decisions_told --levels 0-4 --seeds 50 --shield --workers 2 --out results/told --no-progress
	$(PY) scripts/evaluate.py --controller rescheduler --levels 0-4 --seeds 50 --shield --workers 2 --out results/rescheduler --no-progress
	$(PY) scripts/evaluate.py --controller rescheduler --levels 0-4 --seeds 50 --workers 2 --out results/rescheduler_unshielded --no-progress
	$(PY) scripts/takeover.py --first greedy --at 0.1 0.25 --then pp_decisions_told --levels 3 4 --seeds 50 --shield --workers 2 \
	  --out results/takeover_told --no-progress
	$(PY) scripts/takeover.py --first greedy --at 0.1 0.25 --then rescheduler --levels 3 4 --seeds 50 --shield --workers 2 \
	  --out results/takeover_rescheduler --no-progress
	for c in pp_decisions_told rescheduler; do \
	  $(PY) scripts/expert_robustness.py --controller $$c --shield --levels 2-4 --epsilons 0 0.02 0.05 --by-kind-at 0.02 \
	    --seeds 50 --workers 2 --out results/expert_robustness_$${c#pp_decisions_} --no-progress || exit 1; \
	done
	$(PY) scripts/evaluate.py --controller pp_decisions_told --levels 0-4 --seeds 50 --shield --speed-profile fractional --workers 2 \
	  --out results/fractional_told --no-progress
	$(PY) scripts/evaluate.py --controller rescheduler --levels 0-4 --seeds 50 --shield --speed-profile fractional --workers 2 \
	  --out results/fractional_rescheduler --no-progress
	$(PY) scripts/evaluate.py --controller rescheduler --levels 0-4 --seeds 50 --speed-profile fractional --workers 2 \
	  --out results/fractional_rescheduler_unshielded --no-progress
	# The learned arms' gate: every learned agent and the references, levels 2-4, validation seeds 910-929, shielded.
	$(PY) scripts/evaluate.py --controller greedy conflict_aware maze_paper pp_decisions \
	  results/judge/greedy_arrival/best.judge+greedy results/judge/greedy_advantage/best.judge+greedy \
	  greedy+results/ppo_credit/clone.zip greedy+results/ppo_credit/global/best_model.zip \
	  greedy+results/ppo_credit/train/best_model.zip \
	  results/judge/greedy_advantage/best.judge+results/ppo_credit/train/best_model.zip \
	  results/ppo_credit/dispatch_clone.zip+greedy results/ppo_credit/dispatch_global/best_model.zip+greedy \
	  results/ppo_credit/dispatch_train/best_model.zip+greedy greedy+results/dagger_shield/routing.zip \
	  'mcts(2,10):conflict_aware' maze rescheduler forecast_rule judge greedy+results/make_run/best_model.zip \
	  greedy+results/make_run_plan/best_model.zip greedy+rescheduler \
	  results/shielded_baselines/monolithic/best_model.zip \
	  results/shielded_baselines/dispatch/best_model.zip+results/routing_level1/best_model.zip --levels 2-4 --seeds 20 \
	  --seed-start 910 --shield --workers 2 --out results/learned_gate --no-progress
	# The forecast rule, a heuristic, shielded beside the shielded heuristics and without the shield; the shipped agent
	# (make maze evaluates it, shielded, at both speed profiles) paired by seed with every heuristic row and the planners.
	$(PY) scripts/evaluate.py --controller forecast_rule conflict_aware greedy --levels 0-4 --seeds 50 --shield --workers 2 \
	  --out results/forecast_rule --no-progress
	$(PY) scripts/evaluate.py --controller forecast_rule --levels 0-4 --seeds 50 --workers 2 --out results/forecast_rule_unshielded --no-progress
	$(PY) scripts/compare.py --records results/maze_plan_reading.csv results/baselines.csv results/forecast_rule.csv \
	  results/forecast_rule_unshielded.csv results/rescheduler.csv \
	  --controllers maze@shield rescheduler@shield conflict_aware@shield greedy@shield forecast_rule@shield \
	  conflict_aware greedy forecast_rule $(foreach b,greedy@shield conflict_aware@shield forecast_rule@shield conflict_aware greedy forecast_rule rescheduler@shield,--paired maze@shield $(b)) \
	  --metrics success_rate deadlock_rate --out results/maze_paired
	$(PY) scripts/compare.py --records results/fractional_maze.csv results/judge_fractional.csv results/fractional_shield.csv \
	  results/fractional_rescheduler.csv --controllers maze@shield conflict_aware@shield pp_decisions@shield rescheduler@shield \
	  $(foreach b,conflict_aware@shield pp_decisions@shield rescheduler@shield,--paired maze@shield $(b)) \
	  --metrics success_rate deadlock_rate --out results/fractional_maze_compare
	$(PY) scripts/plan_admissibility.py --controller pp_decisions_told pp_decisions --levels 4 160 320 --seeds 10 --seed-start 900 \
	  --unshielded --out results/told_scale
	$(PY) scripts/plan_admissibility.py --controller rescheduler --levels 4 160 320 --seeds 10 --seed-start 900 --unshielded \
	  --workers 2 --out results/rescheduler_scale
	# Why the guard is off while collecting, and the two MAPF layouts compared (validation seeds 900+).
	$(PY) scripts/evaluate.py --controller guarded:pp_decisions+pp_decisions pp_decisions --levels 1-4 --seeds 8 --seed-start 900 \
	  --workers 2 --out results/guard_expert --no-progress
	$(PY) scripts/evaluate.py --controller guarded:pp_decisions+$(MAZE)_paper_layout/routing.zip guarded:pp_decisions+$(MODELS)/maze_routing.zip \
	  pp_decisions+$(MAZE)_paper_layout/routing.zip pp_decisions+$(MODELS)/maze_routing.zip --levels 1-4 --seeds 30 --seed-start 900 \
	  --workers 2 --out results/mapf_layouts --no-progress
	# The MCTS issue (make mcts): the refined agent and the paper's recipe on 5 levels x 50 seeds; MCTS online at two
	# budgets on 5 levels x 50 seeds (levels 3-4 in a file of their own: about 2 and 3 hours on one core).
	$(PY) scripts/evaluate.py --controller $(REFINED) $(RECIPE) $(REFINED_L13) --levels 0-4 --seeds 50 --workers 2 --out results/mcts_agents --no-progress
	$(PY) scripts/evaluate.py --controller $(MCTS_ONLINE) --levels 0-2 --seeds 50 --workers 2 --out results/mcts_online --no-progress
	$(PY) scripts/evaluate.py --controller $(MCTS_ONLINE) --levels 3-4 --seeds 50 --workers 2 --out results/mcts_online_L34 --no-progress
	$(PY) scripts/compare.py --records results/maze_agent.csv results/pp_decisions.csv results/baselines.csv results/mcts_agents.csv \
	  results/mcts_online.csv results/mcts_online_L34.csv --controllers pp_decisions conflict_aware maze_paper $(REFINED) $(REFINED_L13) $(RECIPE) $(MCTS_ONLINE) \
	  --label "pp_decisions=pp through decisions (the expert)" --label "conflict_aware=conflict-aware + greedy" \
	  --label "maze_paper=imitation only (maze_paper)" --label "$(REFINED)=imitation + MCTS/BC refinement" \
	  --label "$(REFINED_L13)=imitation + MCTS/BC refinement, levels 1-3, 4 iterations" \
	  --label "$(RECIPE)=the paper's recipe (MCTS/BC)" --label "mcts(2,10,0.9):maze_paper=MCTS online, 2 simulations x depth 10" \
	  --label "mcts(4,10,0.9):maze_paper=MCTS online, 4 simulations x depth 10" --out results/mcts
	$(PY) scripts/compare.py --records results/baselines.csv results/pp.csv results/pp_decisions.csv results/learned_baselines.csv \
	  results/maze_agent.csv results/mcts_agents.csv results/rescheduler.csv results/maze_plan_reading.csv \
	  $(SHIELDED)/evaluation_5x50.csv \
	  --controllers greedy conflict_aware dla pp pp_decisions maze_paper $(REFINED) $(RECIPE) greedy+$(LEARNED) conflict_aware+$(LEARNED) $(DISPATCHER)+$(LEARNED) \
	  results/monolithic_level1/best_model.zip results/tree_lstm_level1/best_model.zip rescheduler@shield maze@shield \
	  $(SHIELDED)/monolithic/best_model.zip@shield $(SHIELDED)/dispatch/best_model.zip+$(LEARNED)@shield \
	  --label "maze@shield=the shipped agent (students reading the rescheduler's plan), shielded" \
	  --label "rescheduler@shield=the rescheduler, shielded" \
	  --label "$(SHIELDED)/monolithic/best_model.zip@shield=monolithic MaskablePPO, shielded, per-train credit" \
	  --label "$(SHIELDED)/dispatch/best_model.zip+$(LEARNED)@shield=hierarchical MaskablePPO, shielded, per-train credit" \
	  --label "pp_decisions=pp through decisions" --label "maze_paper=Maze-Flatland agent (imitation)" \
	  --label "$(REFINED)=maze_paper + MCTS/BC refinement" --label "$(RECIPE)=the paper's recipe (MCTS/BC)" --label "greedy+$(LEARNED)=greedy + routing agent" --label "conflict_aware+$(LEARNED)=conflict-aware + routing agent" \
	  --label "$(DISPATCHER)+$(LEARNED)=hierarchical MaskablePPO" \
	  --label "results/monolithic_level1/best_model.zip=monolithic MaskablePPO" \
	  --label "results/tree_lstm_level1/best_model.zip=TreeLSTM" --out results/comparison
	$(PY) scripts/plot_training.py --run "routing agent (routing view)=results/routing_level1" \
	  --run "hierarchical dispatcher (dispatch view)=results/hierarchical_level1" \
	  --run "monolithic MLP=results/monolithic_level1" --run "TreeLSTM (monolithic view)=results/tree_lstm_level1" \
	  --out results/training_curves.png
	# The shipped routing, dispatch and monolithic sections trained 3x as long as make run (results/no_collapse/).
	$(PY) scripts/plot_training.py --metric success --run "routing, make run (level 3, shield, per-train credit)=results/no_collapse/routing_make_run" \
	  --run "routing (level 1, --init pp_decisions, greedy dispatcher)=results/no_collapse/routing" \
	  --run "dispatch (greedy router)=results/no_collapse/dispatch" --run "monolithic, global reward (before)=results/no_collapse/monolithic" \
	  --run "monolithic, per-train credit (the section now)=results/no_collapse/monolithic_train" \
	  --title "validation success, the shipped sections trained 3x as long" --out results/training_curves_success.png

# The shipped agent (`--controller maze`): the information probe with the rescheduler as its expert (levels 2-4 at
# both speed profiles, validation seeds 900-999: its episodes, then one MLP per layer, held-out accuracy and roll-outs
# beside the heuristics; the students on the test seeds of levels 0-4), its paper+oracle_wait students copied into the
# package (update their provenance in sb3_flatland/models/__init__.py), then maze evaluated on the test seeds at both
# profiles. Every stage resumes from logs/; about 60 minutes on 2 cores. The fit is seeded: from the same episodes it
# gives the same weights.
PROBE_MAZE := logs/maze_speeds
maze: $(STAMP)
	$(PY) scripts/information_probe.py --expert rescheduler --variants paper+oracle_wait --levels 2-4 \
	  --speed-profiles constant fractional --train-seeds 60 --test-seeds 20 --rollout-seeds 20 --epochs 20 --final-levels 0-4 \
	  --final-seeds 50 --workers 2 --work $(PROBE_MAZE) --out results/maze_speeds --no-progress
	for layer in dispatch routing; do cp $(PROBE_MAZE)/models/paper+oracle_wait__$$layer.pt $(MODELS)/maze_$$layer.student || exit 1; done
	$(PY) scripts/evaluate.py --controller maze --levels 0-4 --seeds 50 --shield --workers 2 --out results/maze_plan_reading --no-progress
	$(PY) scripts/evaluate.py --controller maze --levels 0-4 --seeds 50 --shield --speed-profile fractional --workers 2 \
	  --out results/fractional_maze --no-progress

# The paper's Maze-Flatland agent (`--controller maze_paper`) by imitation: DAgger + behavioural cloning of
# pp_decisions on the paper's observations, MAPF first (pp dispatching), then MADS (the frozen MAPF routing), then a
# joint round with both learned layers driving (zoo_configs/bc.yml; about 40 minutes on 2 cores). Each stage's run
# lives in logs/maze/bc/{view}_N/ (resume an interrupted one with scripts/train_bc.py --resume RUN_DIR, then rerun the
# later stages). Each stage's reports are exported to results/maze/, its models moved into the package
# (sb3_flatland/models/maze_LAYER.zip, the shipped maze_paper_LAYER; update their provenance in
# sb3_flatland/models/__init__.py).
MAZE := results/maze
MODELS := sb3_flatland/models
maze_paper: $(STAMP)
	$(PY) scripts/train_bc.py --view routing --log-root logs/maze --export $(MAZE) --no-progress
	mv $(MAZE)/routing.zip $(MODELS)/maze_routing.zip
	$(PY) scripts/train_bc.py --view dispatch --driver routing=$(MODELS)/maze_routing.zip --log-root logs/maze --export $(MAZE) --no-progress
	mv $(MAZE)/dispatch.zip $(MODELS)/maze_dispatch.zip
	$(PY) scripts/train_bc.py --view joint --init dispatch=$(MODELS)/maze_dispatch.zip --init routing=$(MODELS)/maze_routing.zip \
	  --log-root logs/maze --export $(MAZE) --no-progress
	for layer in dispatch routing; do mv $(MAZE)/$$layer.zip $(MODELS)/maze_$$layer.zip || exit 1; done

# The design card's MaskablePPO baselines retrained on the shield with per-train credit (level 1, as the unshielded
# ones: results/monolithic_level1/, results/hierarchical_level1/): the monolithic agent, and the hierarchical one's
# dispatcher behind the learned router of results/routing_level1/; each run's folder logs/shielded_baselines/
# maskable_ppo/VIEW_N/ resumes (scripts/train_sb3.py --resume), its model and settings are copied to
# results/shielded_baselines/VIEW/, then both are evaluated on 5 levels x 50 test seeds, shielded (about 15 minutes
# on 2 cores).
SHIELDED := results/shielded_baselines
shielded_baselines: $(STAMP)
	$(PY) scripts/train_sb3.py --view monolithic --level 1 --shield --credit train --timesteps 150000 --no-progress \
	  --eval-workers 1 --log-root logs/shielded_baselines
	$(PY) scripts/train_sb3.py --view dispatch --level 1 --partner $(LEARNED) --shield --credit train --timesteps 60000 \
	  --no-progress --eval-workers 1 --log-root logs/shielded_baselines
	for v in monolithic dispatch; do mkdir -p $(SHIELDED)/$$v && for f in best_model.zip command.txt config.yml \
	  training_time.txt evaluations.npz; do cp logs/shielded_baselines/maskable_ppo/$${v}_1/$$f $(SHIELDED)/$$v/ || exit 1; \
	  done; done
	$(PY) scripts/evaluate.py --controller $(SHIELDED)/monolithic/best_model.zip $(SHIELDED)/dispatch/best_model.zip+$(LEARNED) \
	  --levels 0-4 --seeds 50 --shield --workers 2 --out $(SHIELDED)/evaluation_5x50 --no-progress

# The shipped judge (`--controller judge`): the advantage judge trained on its own shielded roll-outs behind greedy
# routing at levels 0-4 (results/judge/greedy_advantage/), then a threshold and margin per train count chosen on
# validation seeds 900-949 (results/judge_tuning/greedy/), its tuned file copied into the package (update its
# provenance in sb3_flatland/models/__init__.py). Both stages resume when rerun; hours on 2 cores.
JUDGE := results/judge/greedy_advantage
judge: $(STAMP)
	$(PY) scripts/train_judge.py --router greedy --levels 0-4 --shield --label advantage --samples 40 --rounds 3 \
	  --episodes 40 --validation-seeds 10 --thresholds 0.5 --margins 0.05 0.1 0.15 0.2 0.3 --workers 2 --out $(JUDGE) --no-progress
	$(PY) scripts/tune_judge.py --judge $(JUDGE)/best.judge --router greedy --levels 0-4 --shield --validation-seeds 50 \
	  --thresholds 0.0 0.3 0.4 0.5 0.6 --margins 0.0 0.1 0.2 0.3 1.0 --workers 2 --out results/judge_tuning/greedy --no-progress
	cp results/judge_tuning/greedy/tuned.judge $(MODELS)/judge_dispatch.judge

# The MCTS issue's agents (sized for 2 cores): MCTS/BC refinement of the maze agent (the best iteration it trained,
# exported even where the shipped models validate better, to measure it), and the paper's recipe, stage by stage.
mcts: $(STAMP)
	$(PY) scripts/train_bc.py --view maze_mcts --log-root logs/mcts --export results/maze_mcts --export-trained --no-progress
	$(PY) scripts/train_bc.py --view maze_mcts_l13 --log-root logs/mcts --export results/maze_mcts_l13 --export-trained --no-progress
	$(PY) scripts/train_bc.py --recipe paper --log-root logs/mcts --export results/paper_recipe --no-progress

# The joint student's decision gate (results/joint_probe.md; zoo_configs/joint_probe.yml; 3-4 hours on 2 cores):
# every arm's imitation run (logs/probe/bc/SECTION_1; an existing one is resumed, a finished one left as it is),
# the probe over them, then MaskablePPO fine-tuning of the joint clone on level 2 (results/joint_ppo/).
PROBE := logs/probe/bc
JOINT_PPO := logs/ppo_joint/maskable_ppo/timestep_1
PROBE_ARMS := per_train_recovering per_train_full_replan joint_noedges_recovering joint_noedges_full_replan \
  joint_edges_recovering joint_edges_full_replan per_train_recovering_x3 joint_edges_recovering_x3 \
  per_train_recovering_x9 joint_edges_recovering_x9
joint_probe: $(STAMP)
	for s in $(PROBE_ARMS); do \
	  if [ -f $(PROBE)/$${s}_1/config.yml ]; then $(PY) scripts/train_bc.py --resume $(PROBE)/$${s}_1 --no-progress || exit 1; \
	  else $(PY) scripts/train_bc.py --conf zoo_configs/joint_probe.yml --view $$s --log-root logs/probe --no-progress || exit 1; fi; \
	done
	$(PY) scripts/joint_probe.py --arm "(a) per-train, recovering=$(PROBE)/per_train_recovering_1" \
	  --arm "(a) per-train, full replan=$(PROBE)/per_train_full_replan_1" --arm "(b) joint no edges, recovering=$(PROBE)/joint_noedges_recovering_1" \
	  --arm "(b) joint no edges, full replan=$(PROBE)/joint_noedges_full_replan_1" --arm "(c) joint edges, recovering=$(PROBE)/joint_edges_recovering_1" \
	  --arm "(c) joint edges, full replan=$(PROBE)/joint_edges_full_replan_1" --arm "(a) per-train, recovering, 3x data=$(PROBE)/per_train_recovering_x3_1" \
	  --arm "(c) joint edges, recovering, 3x data=$(PROBE)/joint_edges_recovering_x3_1" \
	  --arm "(a) per-train, recovering, 9x data, clone only=$(PROBE)/per_train_recovering_x9_1" \
	  --arm "(c) joint edges, recovering, 9x data, clone only=$(PROBE)/joint_edges_recovering_x9_1" --workers 2 --out results/joint_probe --no-progress
	# The joint dispatcher within the dispatch guard, against maze's (validation seeds 900-919 of levels 2-3).
	$(PY) scripts/evaluate.py --controller "guarded:$(PROBE)/joint_edges_recovering_1/timestep.zip+$(MODELS)/maze_routing.zip" maze_paper \
	  "guarded:$(PROBE)/joint_edges_recovering_1/timestep.zip+greedy" "guarded:$(MODELS)/maze_dispatch.zip+greedy" --levels 2 3 \
	  --seeds 20 --seed-start 900 --workers 2 --out results/joint_guarded_dispatch --no-progress
	# RL after imitation: MaskablePPO from arm (c)'s clone (zoo_configs/maskable_ppo.yml, section timestep), the clone and
	# greedy on the 50 test seeds of level 2; the run, its validation curve and both models in results/joint_ppo/.
	test -f $(JOINT_PPO)/evaluation.md || $(PY) scripts/train_sb3.py --view timestep --level 2 \
	  --init $(PROBE)/joint_edges_recovering_1/timestep.zip --log-root logs/ppo_joint --no-progress
	mkdir -p results/joint_ppo
	for f in evaluation.md evaluation.csv evaluation.png config.yml command.txt training_time.txt best_model.zip; do \
	  cp $(JOINT_PPO)/$$f results/joint_ppo/$$f || exit 1; done
	cp $(PROBE)/joint_edges_recovering_1/timestep.zip results/joint_ppo/clone.zip
	$(PY) scripts/plot_training.py --metric success --run "joint student, MaskablePPO from its clone (level 2)=$(JOINT_PPO)" \
	  --out results/joint_ppo/curve.png

# The ray extra is installed above, so its tests must run (tests/extras.py): a skip would hide a broken install.
test: $(STAMP)
	SB3_FLATLAND_REQUIRE_EXTRAS=ray $(PY) -m pytest -q

# The development loop (under 2 minutes on 2 cores): every test except those marked slow in tests/conftest.py (they
# train, tune, install, re-play records, start other processes or play many episodes); make test above runs them all.
# pytest's exit 5 (nothing collected) fails the target like any failure.
test-fast: $(STAMP)
	SB3_FLATLAND_REQUIRE_EXTRAS=ray $(PY) -m pytest -q -m "not slow"

# Mutation testing of sim/shield.py, sim/deadlocks.py and sim/metrics.py against the fast tests that reach them (mutmut,
# one process, in the copy build/mutation/; resumes, --fresh starts over): results/mutation.md.
mutation: $(STAMP)
	$(PY) scripts/mutation.py

# The RLlib example (scripts/train_rllib.py, docs/multi_agent.md): its own venv with the rllib extra (RLlib pins
# versions the main one does not take), the example's test with RLlib required, then 10 PPO iterations on level 0
# (about 5 minutes on 2 cores) into results/rllib_level0/.
RLLIB_VENV := .venv-rllib
RLLIB_PY := $(RLLIB_VENV)/bin/python
$(RLLIB_VENV)/.install-stamp: setup.cfg pyproject.toml
	test -x $(RLLIB_PY) || $(PYTHON) -m venv $(RLLIB_VENV)
	$(RLLIB_PY) -m pip install -q --upgrade pip
	$(RLLIB_PY) -c "import torch" 2>/dev/null || $(RLLIB_PY) -m pip install -q torch==2.13.0
	$(RLLIB_PY) -m pip install -q -e ".[dev,rllib]"
	touch $@
rllib: $(RLLIB_VENV)/.install-stamp
	SB3_FLATLAND_REQUIRE_EXTRAS=ray.rllib $(RLLIB_PY) -m pytest -q tests/test_rllib_example.py
	$(RLLIB_PY) scripts/train_rllib.py --level 0 --iterations 10 --out results/rllib_level0

bench: $(STAMP)
	$(PY) scripts/bench.py

clean:
	rm -rf $(VENV) *.egg-info
