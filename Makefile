# Two entry points: `make run` (the end-to-end demo) and `make test` (the test suite).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test install lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip >/dev/null
	$(BIN)/pip install -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/semiquad demo --out out

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

lint: $(STAMP)
	$(BIN)/ruff check semiquad_jax tests benchmarks experiments
	$(BIN)/ruff format --check semiquad_jax tests benchmarks experiments

bench: $(STAMP)
	$(BIN)/python benchmarks/speed.py --quick --out benchmarks/results/speed_quick.json

clean:
	rm -rf $(VENV) out .pytest_cache
