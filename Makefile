# The two set-up commands of the README: `make run` (the main job) and `make test`.
# Each creates .venv on first use (scripts/bootstrap.sh).
VENV := .venv
BIN := $(VENV)/bin
# The scripted expert drives until the DINOv2-ACT policy succeeds often enough to calibrate on
# (see the README); drop `--policy expert` for the policy-driven run.
ARGS ?= --scenario ring_drop --intervene pause --policy expert

.PHONY: setup run test test-slow lint bench
setup:
	@bash scripts/bootstrap.sh

run: setup
	$(BIN)/twin run $(ARGS)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy monitor intervene

test: lint
	$(BIN)/python -m pytest -q

test-slow: setup
	$(BIN)/python -m pytest -q -m slow
