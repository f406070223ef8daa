# Two entry points: `make run` (set up, then the main job) and `make test` (set up, then the test suite).
# Both create .venv and install on first use; later runs reuse it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.install-stamp

.PHONY: run test setup clean bench baselines

$(STAMP): setup.cfg pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# CPU build of PyTorch (a plain `torch` may pull a multi-GB CUDA build); any torch>=2.3 works.
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

# The main job: train a routing agent (MaskablePPO, level 1, GreedyDispatcher partner, ~10 min on
# 2 cores) and print its evaluation against GreedyRouter on the 50 test seeds.
run: $(STAMP)
	$(PY) scripts/train_sb3.py --algo maskable_ppo --view routing --level 1 --partner greedy

# The baseline table of results/baselines.md, quickly: greedy and Deadlock Avoidance on level 0.
baselines: $(STAMP)
	$(PY) scripts/evaluate.py --controller greedy dla --levels 0 --seeds 10 --out logs/quickstart/level0

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) scripts/bench.py

clean:
	rm -rf $(VENV) *.egg-info
