# Two entry points for a fresh clone: `make demo` (set up, then run the main job on the virtual testbed) and
# `make test` (set up, then run the checks). Both create the virtual environment themselves.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The main job: train the paper's agent on the virtual testbed (about 4 minutes on 2 CPU cores), then test it with
# the paper's until-goal protocol. SAC reaches P_goal 0.85 in about 3 of 4 episodes after 2e4 steps (benchmarks/learning.py).
DEMO_ALGO ?= sac
DEMO_STEPS ?= 20000
DEMO_RUN := runs/demo-$(shell date +%Y%m%d-%H%M%S)

.PHONY: setup demo test test-fast bench clean

setup: $(STAMP)

# torch is installed first and pinned: a bare requirement would pull a multi-GB CUDA build. On a machine whose
# package index does not give the CPU build, name PyTorch's CPU index: make test TORCH_INDEX=https://download.pytorch.org/whl/cpu
TORCH_INDEX ?=
TORCH_FROM := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX),)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH_FROM) torch==2.13.0
	$(BIN)/python -m pip install --quiet -e ".[dev,lab]"
	touch $(STAMP)

demo: setup
	$(BIN)/fibercouple train --algo $(DEMO_ALGO) --steps $(DEMO_STEPS) --out $(DEMO_RUN) --set train.eval_every_steps=10000
	$(BIN)/fibercouple evaluate $(DEMO_RUN) --protocol until-goal --tries 100

# The suite runs in two processes (pytest-xdist), one per core of the lab PC it is sized for, one torch thread each;
# worksteal lets an idle process take tests from a busy one (7.3 min against 9.1 with the default, one run each).
test: setup
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/mypy
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 --dist worksteal

# The edit loop: the unit tests that take seconds (those marked slow, and the integration tests, are left to `make test`).
test-fast: setup
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 --dist worksteal -m "not slow" tests/unit

bench: setup
	$(BIN)/python benchmarks/env_speed.py

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .ruff_cache
