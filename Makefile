# The two quick-start commands (see README): `make run` and `make test`.
# Each creates its own virtual environment in .venv on first use.
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run serve test lint typecheck unit acceptance sim bench clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $@

# The main job: the gateway with the emulated cell flies the paper's scenario through
# EGM, the leg-length stream and MAVLink to TOUCHDOWN, records and reports it, and stops.
run: $(STAMP)
	$(BIN)/hilgw run --fly paper --exit

# The gateway with the emulated cell, serving REST + dashboard until Ctrl-C.
serve: $(STAMP)
	$(BIN)/hilgw run

# The paper's run on simulated time (no processes): CSV + figures in seconds.
sim: $(STAMP)
	$(BIN)/hilgw sim --scenario paper

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	scripts/ensure-chromium
	$(BIN)/pytest -q

test: lint typecheck unit

# Issue 14's acceptance on this host: the main job with the whole cell limited to one
# core (scripts/cpu-limit 1.0). Its outcome depends on the host's hour (BENCHMARKS.md,
# "Robustness"), so it is not part of `make test`.
acceptance: $(STAMP)
	$(BIN)/pytest -q -m acceptance

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache
