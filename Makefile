# erra-hub: two commands for a fresh machine: `make quickstart` and `make test`.
PYTHON ?= $(shell pyenv root 2>/dev/null)/versions/3.12.1/bin/python
ifeq ($(wildcard $(PYTHON)),)
PYTHON := python3.12
endif
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: quickstart test install lint bench clean oracle viewer-check readme-images artifacts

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

# The regression artefacts under tests/artifacts/ (tests/regression_artifacts.py). Only for a change
# that alters behaviour on purpose: ARGS=oracle (the simulator, the oracle, the skills) or ARGS=policies.
artifacts: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/python tests/regression_artifacts.py $(ARGS)

quickstart: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/erra-run recipes/quickstart.yaml

oracle: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/erra-oracle --tasks all --episodes-per-task 100 --workers 2 --out outputs/oracle_100.json

# An episode in Rerun's web viewer, in headless Chromium, checked from a screenshot (not part of
# `make test`: it needs Chromium, which it apt-get installs when run as root). Exit 2: a tool is missing.
viewer-check: $(STAMP)
	$(BIN)/python -c "import websocket" 2>/dev/null || $(BIN)/pip install --quiet -e ".[viewer]"
	HF_HUB_OFFLINE=1 $(BIN)/python -m erra_hub.viz.viewer_check --install --out outputs/viewer_check $(ARGS)

# The README's pictures under docs/images/ (the viewer screenshot needs `make viewer-check`'s tools).
readme-images: viewer-check
	HF_HUB_OFFLINE=1 $(BIN)/python docs/readme_images.py --viewer-shot outputs/viewer_check/viewer.png

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_sim.py

clean:
	rm -rf $(VENV) outputs
