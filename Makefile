# Virtual Trainer. `make run` and `make test` each set up .venv on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# Python keeps the bytecode of what it imports (in .venv and the ignored __pycache__ folders),
# even where PYTHONDONTWRITEBYTECODE is set: every process of a night or a test run (CLI, Dask
# workers, the site's pool) would otherwise compile pandas, prefect and ours again, seconds each.
unexport PYTHONDONTWRITEBYTECODE

.DEFAULT_GOAL := help
.PHONY: help run test bench lint clean demo

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-8s %s\n", $$1, $$2}'

# uv installs in seconds what pip takes two minutes for; pip where uv cannot be had.
define install
	@if $(BIN)/python -m pip install -q 'uv>=0.5' && $(BIN)/uv pip install -q --python $(BIN)/python -e '$(1)'; then :; else \
		echo "uv could not install: installing with pip (a few minutes)"; \
		$(BIN)/python -m pip install -q --upgrade pip && $(BIN)/python -m pip install -q -e '$(1)'; fi
endef

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "installing into $(VENV) ..."
	$(call install,.[dev])
	@touch $(STAMP)

run: $(STAMP) ## set up, then run the nightly job on the demo clinic under ./data (made on first use)
	$(BIN)/vtrainer demo --run

test: $(STAMP) ## set up, then run the test suite (one worker per core; a module's tests stay on one)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

bench: $(STAMP) ## benchmarks against the peers (installs the bench extras)
	$(call install,.[dev,bench])
	$(BIN)/python benchmarks/bench_parse.py
	$(BIN)/python benchmarks/bench_align.py
	$(BIN)/python benchmarks/bench_nightly.py
	@if [ -d ../shared/data/bvh ]; then \
		$(BIN)/python benchmarks/recognition_eval.py && $(BIN)/python benchmarks/state_velocity.py; \
	else echo "skipping recognition_eval and state_velocity: they need ../shared/data/bvh"; fi

lint: $(STAMP) ## ruff
	$(BIN)/ruff check pipeline flows schemas warehouse tests benchmarks

clean: ## remove the virtualenv and generated data
	rm -rf $(VENV) data .pytest_cache
