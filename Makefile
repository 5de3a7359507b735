# erra-hub: two commands for a fresh machine: `make quickstart` and `make test`.
PYTHON ?= $(shell pyenv root 2>/dev/null)/versions/3.12.1/bin/python
ifeq ($(wildcard $(PYTHON)),)
PYTHON := python3.12
endif
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: quickstart test install lint bench clean oracle

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	HF_HUB_OFFLINE=1 $(BIN)/python -m pytest tests

quickstart: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/erra-run recipes/quickstart.yaml

oracle: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/erra-oracle --tasks all --episodes-per-task 100 --workers 2 --out outputs/oracle_100.json

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_sim.py

clean:
	rm -rf $(VENV) outputs
