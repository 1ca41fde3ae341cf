# The two set-up commands of the README: `make run` (the main job) and `make test`.
# Each creates .venv on first use (scripts/bootstrap.sh).
VENV := .venv
BIN := $(VENV)/bin
# The headline run: the DINOv2-ACT policy drives (add `--policy expert` for the scripted expert).
ARGS ?= --scenario ring_drop --intervene pause

.PHONY: setup browser run test test-slow lint bench
setup:
	@bash scripts/bootstrap.sh

browser:
	@bash scripts/browser.sh

run: setup
	$(BIN)/twin run $(ARGS)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy registry twin scenarios policy monitor intervene bridge lab dvrk_twin benchmarks
	$(BIN)/lint-imports

test: lint browser
	$(BIN)/python -m pytest -q

test-slow: setup
	$(BIN)/python -m pytest -q -m slow
