# capturekit: `make run` sets up, runs the mission on the paper's scenario and writes its
# report (RUN/report/index.html); stages already up to date are skipped;
# `make test` sets up and runs the checks and the test suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RUN    ?= data/runs/paper2010

.PHONY: setup run test test-all lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/capturekit run --run $(RUN)

lint: $(STAMP)
	$(BIN)/ruff check capturekit tests
	$(BIN)/mypy
	$(BIN)/lint-imports

test: lint
	$(BIN)/python -m pytest -q -m "not slow"

test-all: lint
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/capturekit bench sim
	$(BIN)/capturekit bench render

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
