# mtlpose: `make sweep` runs the main job, `make test` the tests. Each installs what is missing first.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
GRID ?= quick
# the dataset a grid trains on: the paper grid renders the paper preset, every other grid the quick one
DATA ?= $(if $(filter paper,$(GRID)),paper,quick)
ARGS ?=
# test processes side by side (pytest-xdist); worksteal keeps both busy when a few tests are long
TEST_JOBS ?= 2

.DEFAULT_GOAL := help
.PHONY: help install services data sweep front learn report ui test check lint bench goldens clean

help: ## list the targets
	@grep -hE '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  %-10s %s\n", $$1, $$2}'

install: $(STAMP) ## create .venv with mtlpose and its dependencies (a second run does nothing)

$(STAMP): pyproject.toml
	@command -v python3.11 >/dev/null || { echo "python3.11 is required"; exit 1; }
	test -x $(PY) || python3.11 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	bash render/install_llvm.sh
	@# Debian's Chromium for the browser test of the MLflow UI (skipped with a reason without it)
	command -v chromium >/dev/null || { apt-get update -qq && apt-get install -y -qq chromium >/dev/null; } \
		|| echo "chromium could not be installed: the browser test will be skipped"
	touch $(STAMP)

data: $(STAMP) ## render the grid's dataset into data/$(DATA) (skips what is already rendered)
	$(VENV)/bin/mtlpose-render preset=$(DATA)

sweep: data ## the main job: the quick task x weighting grid, tracked in MLflow, then the report
	$(VENV)/bin/mtlpose-train -m sweep=$(GRID) $(ARGS)

front: data ## the fixed-weight front of the quick grid, after make sweep: PH weights, S's scale, held-fixed twins
	$(VENV)/bin/mtlpose-train -m sweep=front $(ARGS)

learn: $(STAMP) ## the evidence run: render data/learn, then one PH run (~11 CPU minutes) vs untrained + prior
	$(VENV)/bin/mtlpose-render preset=learn
	$(VENV)/bin/mtlpose-train experiment=learn $(ARGS)

report: $(STAMP) ## rebuild the report of the latest sweep from MLflow
	$(VENV)/bin/mtlpose-report $(ARGS)

ui: $(STAMP) ## MLflow UI on http://127.0.0.1:5000 over the default store; prints the latest sweep's URL
	@$(PY) -m mtlpose.sweep.ui sqlite:///$(CURDIR)/outputs/mlflow.db quick
	$(VENV)/bin/mlflow ui --backend-store-uri sqlite:///$(CURDIR)/outputs/mlflow.db --host 127.0.0.1 --port 5000

services: ## the real services the integration tests start (SLURM, MariaDB, PostgreSQL): installed when missing
	@bash tests/services/install.sh

test: $(STAMP) services ## run the test suite (two processes; the 15 slowest tests listed at the end)
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist worksteal --durations=15 $(ARGS)

goldens: $(STAMP) ## regenerate the recorded report the tests compare with (after a deliberate report change)
	$(PY) -m tests.sweep.recorded.replay

check: $(STAMP) ## the quick tier: every test but the real launches (sweeps, servers, DDP, Ray, browser)
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist worksteal -m "not slow" --durations=5 $(ARGS)

lint: $(STAMP) ## ruff's lint and format checks (as CI runs them)
	$(VENV)/bin/ruff check src tests render bench
	$(VENV)/bin/ruff format --check src tests render bench

bench: $(STAMP) ## benchmarks: ratios measured side by side in one run
	@for b in bench/[!_]*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean: ## remove outputs, rendered data and caches (keeps .venv)
	rm -rf outputs multirun data .pytest_cache .ruff_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
