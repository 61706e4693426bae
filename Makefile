# cotwin: make install | run | test | test-slow | lint | bench
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
HOST ?= 127.0.0.1
PORT ?= 8000
VISER_PORT ?= 8080

.PHONY: install run test test-slow lint bench format system-deps clean

$(BIN)/python:
	@$(PY) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "cotwin needs Python 3.11+")'
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# Re-installs only when pyproject.toml or the frontend's package files change.
$(VENV)/.install-stamp: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $@

frontend/node_modules/.stamp: frontend/package.json frontend/package-lock.json
	cd frontend && npm ci --no-audit --no-fund --loglevel=error
	@touch $@

# numba compiles the kernels once per checkout and caches them next to their sources
# (sim/kernels/__pycache__): ahead of the first tick, so that neither the live server's 1 kHz
# loop nor each test worker waits for the compiler. Again when a kernel's source changes; a
# failed warm-up only means that the kernels compile on first use (sim/kernels/warm.py), and
# the tests say what is broken.
KERNELS_STAMP := sim/kernels/__pycache__/.warm-stamp
$(KERNELS_STAMP): $(VENV)/.install-stamp $(wildcard sim/kernels/*.py)
	$(BIN)/python -m sim.kernels.warm || echo "kernel warm-up failed: they compile on first use" >&2
	@mkdir -p $(@D) && touch $@

install: $(VENV)/.install-stamp frontend/node_modules/.stamp $(KERNELS_STAMP)

run: install
	$(BIN)/cotwin serve --host $(HOST) --port $(PORT) --viser-port $(VISER_PORT)

# Debian's chromium for the browser tests (never a downloaded browser).
system-deps:
	@if [ ! -x /usr/bin/chromium ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else echo "browser tests need /usr/bin/chromium: sudo apt-get install chromium" >&2; exit 1; fi; \
	fi

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: install
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The default suite: everything but the tests marked slow (one run of each scenario is in it),
# on two pytest-xdist workers (the browser tests all on one: tests/conftest.py); the 15
# longest tests are listed at the end. TEST_WORKERS=0 runs it in this one process.
TEST_WORKERS ?= 2
test: install system-deps lint
	$(BIN)/python -m pytest -q -p no:cacheprovider -m "not slow" --durations=15 \
	  -n $(TEST_WORKERS) --dist loadgroup

# The long scenario sweeps (@pytest.mark.slow); CI runs them after `make test`.
test-slow: install
	$(BIN)/python -m pytest -q -p no:cacheprovider -m slow

bench: install
	$(BIN)/python -m bench.run --out bench.json

clean:
	rm -rf $(VENV) frontend/node_modules .mypy_cache .ruff_cache .pytest_cache
