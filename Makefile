# The two commands a newcomer needs: `make run` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
FRONTEND_STAMP := frontend/dist/index.html

NODE_STAMP := frontend/node_modules/.installed-stamp

.PHONY: run test lint format frontend venv bench screenshots clean chromium docker-compose

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

frontend: $(FRONTEND_STAMP)

# Reinstalled whenever the lock file changes (a checkout that adds a package, e.g. axe-core
# for the browser tests, must not keep an older node_modules).
$(NODE_STAMP): frontend/package-lock.json
	cd frontend && npm ci --no-audit --no-fund
	touch $(NODE_STAMP)

$(FRONTEND_STAMP): $(NODE_STAMP) $(shell find frontend -path frontend/node_modules -prune -o -path frontend/dist -prune -o -type f -print 2>/dev/null)
	cd frontend && npm run build

# The browser tests run in Debian's Chromium; `make test` installs it when it can (root
# with apt-get) and otherwise stops with the command to run, rather than skipping them.
chromium:
	@command -v chromium >/dev/null 2>&1 || test -x "$${LFD_CHROMIUM:-/usr/bin/chromium}" || { \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
			echo "make test: installing Debian's chromium for the browser tests"; \
			export DEBIAN_FRONTEND=noninteractive; \
			apt-get update -qq && apt-get install -y -qq chromium >/dev/null; \
		else \
			echo "make test: the browser tests need Chromium; install it with"; \
			echo "  sudo apt-get install chromium   (or set LFD_CHROMIUM=/path/to/chromium)"; \
			exit 1; \
		fi; }

# tests/docker validates docker/compose.yaml with Debian's docker-compose (it runs `config`
# without a Docker daemon); installed like Chromium.
docker-compose:
	@command -v docker-compose >/dev/null 2>&1 || { \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
			echo "make test: installing Debian's docker-compose for the compose check"; \
			export DEBIAN_FRONTEND=noninteractive; \
			apt-get update -qq && apt-get install -y -qq docker-compose >/dev/null; \
		else \
			echo "make test: the compose check needs docker-compose; install it with"; \
			echo "  sudo apt-get install docker-compose"; \
			exit 1; \
		fi; }

run: venv frontend
	$(BIN)/lfd-study demo

# One worker per core, a test file per worker at a time (its module-scoped servers stay in
# one process); `make test PYTEST_ARGS=-n0` runs serially.
PYTEST_ARGS ?= -n auto --dist loadfile

test: venv frontend chromium docker-compose
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

lint: venv
	$(BIN)/ruff check server tests benchmarks
	$(BIN)/ruff format --check server tests benchmarks
	$(BIN)/mypy

format: venv
	$(BIN)/ruff format server tests benchmarks
	$(BIN)/ruff check --fix server tests benchmarks

bench: venv
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_learning.py
	$(BIN)/python benchmarks/bench_ws.py
	$(BIN)/python benchmarks/bench_ws.py --burst

screenshots: venv frontend chromium
	LFD_UPDATE_SCREENSHOTS=1 $(BIN)/python -m pytest -q tests/browser/test_participant_browser.py

clean:
	rm -rf $(VENV) frontend/dist frontend/node_modules .mypy_cache .ruff_cache .pytest_cache
