# Two commands from a fresh clone: `make run` (the default job) and `make test`.
# Each creates the virtual environment in .venv when it is missing or stale. It has the
# `cluster` extra (Ray) too, so that the tests of `vtl sweep --backend ray` run.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench results clean

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev,cluster]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/vtl run

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy comms itc agents sim logs

# Two pytest-xdist workers, a test file to a worker (tests/conftest.py's groups), in the
# order collected: the readers of the background sweep of `short` runs last.
test: lint
	$(BIN)/pytest -n 2 --dist loadgroup --no-loadscope-reorder --durations=15

bench: $(STAMP)
	$(BIN)/vtl bench

# docs/results.md from a clean clone: every sweep that backs it (hours on 2 cores; a
# sweep run again skips the runs it has), then the page and its figures.
SWEEP_OPTS ?=
results: $(STAMP)
	$(BIN)/vtl sweep experiments/paper.toml --out runs/paper $(SWEEP_OPTS)
	$(BIN)/vtl sweep experiments/servable.toml --out runs/servable $(SWEEP_OPTS)
	$(BIN)/vtl sweep experiments/capacity.toml --out runs/capacity $(SWEEP_OPTS)
	$(BIN)/vtl sweep experiments/faults.toml --out runs/faults $(SWEEP_OPTS)
	$(BIN)/vtl results --paper runs/paper --servable runs/servable \
		--capacity runs/capacity --faults runs/faults --out docs

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
