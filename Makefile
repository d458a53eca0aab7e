# Two entry points: `make run` (the end-to-end demo) and `make test` (the test suite).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The optional dependencies installed with the package: `make EXTRAS=dev,cluster test` adds Ray
# (the Ray executor's tests skip without it; CI installs it, .ci/run).  A stamp per set of extras.
EXTRAS ?= dev
comma := ,
STAMP := $(VENV)/.installed-$(subst $(comma),+,$(EXTRAS))

.PHONY: run test test-slow install lint bench aot clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip >/dev/null
	$(BIN)/pip install -e ".[$(EXTRAS)]"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/semiquad demo --out out

# Two pytest-xdist workers (the 2 cores), each test file on one worker (module fixtures built once);
# the compilation cache in .jax_cache/ is shared by the workers and kept between runs (tests/conftest.py).
# `make test`: every test but the few marked slow (each a minute or more of compiling, cold);
# `make test-slow`: those (CI runs both, .ci/run).
TEST_WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=15

test: $(STAMP)
	$(PYTEST) -m "not slow" tests

test-slow: $(STAMP)
	$(PYTEST) -m slow tests

lint: $(STAMP)
	$(BIN)/ruff check semiquad_jax tests benchmarks experiments scripts
	$(BIN)/ruff format --check semiquad_jax tests benchmarks experiments scripts

bench: $(STAMP)
	$(BIN)/python benchmarks/speed.py --quick --out benchmarks/results/speed_quick.json

# The exports that ship with the package (semiquad_jax/data/aot): rebuild after changing the
# simulator or the metrics (tests/test_aot.py says when they are stale).
aot: $(STAMP)
	$(BIN)/python scripts/ship_exports.py

clean:
	rm -rf $(VENV) out .pytest_cache .jax_cache
