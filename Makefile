# The two commands a newcomer needs: `make run` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
FRONTEND_STAMP := frontend/dist/index.html

.PHONY: run test lint format frontend venv bench screenshots clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

frontend: $(FRONTEND_STAMP)

$(FRONTEND_STAMP): $(shell find frontend -path frontend/node_modules -prune -o -path frontend/dist -prune -o -type f -print 2>/dev/null)
	@if [ -f frontend/package.json ]; then \
		cd frontend && (test -d node_modules || npm ci --no-audit --no-fund) && npm run build; \
	else mkdir -p frontend/dist && echo '<!doctype html><title>lfd-study</title>' > $(FRONTEND_STAMP); fi

run: venv frontend
	$(BIN)/lfd-study demo

test: venv frontend
	$(BIN)/python -m pytest -q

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

screenshots: venv frontend
	LFD_UPDATE_SCREENSHOTS=1 $(BIN)/python -m pytest -q tests/browser/test_participant_browser.py

clean:
	rm -rf $(VENV) frontend/dist frontend/node_modules .mypy_cache .ruff_cache .pytest_cache
