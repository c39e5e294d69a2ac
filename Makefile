# Reverie: the two commands of the quick start are `make train` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
RECIPE ?= bc_wood
ARGS ?=
# pytest workers: one per core of the 2-core box the suite is sized for; each test file stays on one
# worker, so a module's fixtures are built once. The Ray tests run after, alone: their actors and
# gloo groups must connect within Ray's and torch's timeouts, which a busy second worker can break
JOBS ?= 2
RAY_TESTS := tests/pipeline/test_ray_collector.py

.PHONY: setup train test lint format bench clean

# torch goes in first, from the CPU build; the package then finds it satisfied.
$(BIN)/reverie: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

setup: $(BIN)/reverie

train: setup
	$(BIN)/reverie train recipe=$(RECIPE) $(ARGS)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

test: lint
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile --ignore=$(RAY_TESTS)
	$(BIN)/python -m pytest -q $(RAY_TESTS)

bench: setup
	$(BIN)/python benchmarks/envs.py

clean:
	rm -rf runs outputs .pytest_cache
