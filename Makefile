# Every target that runs code first makes sure .venv matches requirements.lock (a no-op when it does).
SHELL := /bin/bash
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Python 3.12 first (JAX >= 0.11 needs it; the GPU image runs it), then any python3 >= 3.11.
PYTHON ?= $(shell for p in python3.12 $$(pyenv root 2>/dev/null)/versions/3.12*/bin/python3.12 python3; do \
  "$$p" -c 'import sys; assert sys.version_info >= (3, 11)' >/dev/null 2>&1 && { echo "$$p"; break; }; done)
ARGS ?=
# Test workers (pytest-xdist, files grouped by the programs they compile: tests/conftest.py): the
# suite is mostly XLA compilation, which is single-threaded, so 2 workers use both of CI's 2 cores.
JOBS ?= 2
# uv installs the lock in parallel and compiles its bytecode on every core: a fresh venv in less than
# half pip's time (CHANGELOG.md, 2026-12-23). Where uv cannot reach the index (it does not read
# pip.conf), pip installs the same lock.
UV := uv==0.13.15
UV_PIP := $(BIN)/python -m uv pip install -q --python $(BIN)/python --compile-bytecode
PIP := $(BIN)/python -m pip install -q --disable-pip-version-check

.PHONY: venv lint test test-slow run-halfcheetah run-inverted-pendulum run-halfcheetah-paper run-pets-cpu run-pets-cpu-50k run-pets run-mbpo-cpu mbmf bench ablations clean

venv: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: no Python >= 3.11 found (set PYTHON=...)"; exit 1; }
	@echo "setting up $(VENV) with $(PYTHON)"
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) $(UV) && $(UV_PIP) -r requirements.lock \
	  && $(UV_PIP) --no-deps --no-build-isolation -e . || { echo "uv could not install; pip instead"; $(PIP) -r requirements.lock \
	  && { $(PIP) --no-deps --no-build-isolation -e . || $(PIP) --no-deps -e .; }; }
	@touch $(STAMP)

# `make test` checks the formatting and lint first (ruff, configured in pyproject.toml).
test: lint
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadgroup --durations=15 $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadgroup -m slow $(ARGS)

run-halfcheetah: $(STAMP)
	$(BIN)/python -m mbrl_jax run halfcheetah --preset cpu $(ARGS)

# The fastest first run: the pole held for all 1000 steps within 1-3 minutes on 2 cores (docs/RESULTS.md).
run-inverted-pendulum: $(STAMP)
	$(BIN)/python -m mbrl_jax run inverted_pendulum --preset cpu $(ARGS)

run-halfcheetah-paper: $(STAMP)
	$(BIN)/python -m mbrl_jax run halfcheetah --preset paper $(ARGS)

run-pets-cpu: $(STAMP)
	$(BIN)/python -m mbrl_jax run halfcheetah --preset pets-cpu $(ARGS)

run-pets-cpu-50k: $(STAMP)
	$(BIN)/python -m mbrl_jax run halfcheetah --preset pets-cpu-50k $(ARGS)

run-pets: $(STAMP)
	$(BIN)/python -m mbrl_jax run halfcheetah --preset pets $(ARGS)

# MBPO (SAC on branched model rollouts) sized for the 2-core CPU: 50 k real steps (docs/RESULTS.md).
run-mbpo-cpu: $(STAMP)
	$(BIN)/python -m mbrl_jax mbpo halfcheetah --preset mbpo-cpu $(ARGS)

# MB-MF from a finished run: make mbmf RUN=runs/halfcheetah-cpu-s0-... [ARGS="--preset paper"]
mbmf: $(STAMP)
	@test -n "$(RUN)" || { echo "usage: make mbmf RUN=<run directory of make run-halfcheetah> [ARGS=...]"; exit 2; }
	$(BIN)/python -m mbrl_jax mbmf $(RUN) $(ARGS)

bench: $(STAMP)
	$(BIN)/python experiments/bench.py --write $(ARGS)

ablations: $(STAMP)
	$(BIN)/python -m mbrl_jax sweep --studies all --out runs/ablations $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .jax_cache
