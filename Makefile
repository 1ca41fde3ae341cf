# The two set-up commands of the README: `make run` (the main job) and `make test`.
# Each creates .venv on first use (scripts/bootstrap.sh).
VENV := .venv
BIN := $(VENV)/bin
ARGS ?= --seed 0 --out runs/sim

.PHONY: setup run test test-slow lint bench
setup:
	@bash scripts/bootstrap.sh

run: setup
	$(BIN)/twin sim $(ARGS)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy monitor intervene

test: lint
	$(BIN)/python -m pytest -q

test-slow: setup
	$(BIN)/python -m pytest -q -m slow
