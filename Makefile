# pcframework: two commands on a fresh machine with Python 3.11:
#   make demo   set up .venv and run the main job on the offline default (replay LLM)
#   make test   set up .venv and run the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
PCF    := $(VENV)/bin/pcf
STAMP  := $(VENV)/.pcf-installed
DEMO_STAMP := $(VENV)/.pcf-demo-installed

DEMO_TASK  ?= minigrid/doorkey-8x8
# 200k: with the task's default episodic counts c0 passes 90 % training success at 172k
# on seed 0 (docs/benchmarks/learning/minigrid__doorkey-8x8__episodic-counts.json).
DEMO_ARGS  ?= --samples 2 --steps 200000 --seeds 3 --episodes 20 --baselines sparse

export LITELLM_LOCAL_MODEL_COST_MAP := True
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: install demo test test-all lint format bench docs clean

$(STAMP): pyproject.toml plugins/minigrid/pyproject.toml plugins/mujoco/pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# The CPU build of torch first (an unpinned torch pulls a multi-GB CUDA build).
	$(PIP) install -q "torch==2.13.0"
	$(PIP) install -q -e ".[dev,docs,ray]" -e plugins/minigrid -e plugins/mujoco
	touch $(STAMP) $(DEMO_STAMP)

# The demo needs only the framework and the MiniGrid plugin (no test, docs, Ray or MuJoCo).
$(DEMO_STAMP): pyproject.toml plugins/minigrid/pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q "torch==2.13.0"
	$(PIP) install -q -e . -e plugins/minigrid
	touch $(DEMO_STAMP)

install: $(STAMP)

demo: $(DEMO_STAMP)
	$(PCF) run $(DEMO_TASK) $(DEMO_ARGS)

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q --durations=20  # the slowest tests, to keep .ci/run under 15 minutes
	$(VENV)/bin/mkdocs build --strict -d $(VENV)/site  # no -q: it hides the warnings strict fails on

test-all: $(STAMP)
	$(PY) -m pytest -q -m ""

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	$(PY) benchmarks/sandbox_overhead.py
	$(PY) benchmarks/reward_overhead.py
	$(PY) benchmarks/snapshot_cost.py

docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict -d site

clean:
	rm -rf $(VENV) build dist site *.egg-info
