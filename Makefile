# erra-hub: two commands for a fresh machine: `make quickstart` and `make test`.
PYTHON ?= $(shell pyenv root 2>/dev/null)/versions/3.12.1/bin/python
ifeq ($(wildcard $(PYTHON)),)
PYTHON := python3.12
endif
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# `make paper`: the paper's Tab. 2 and Tab. 3 in one run (recipes/paper_cpu.yaml; its budget is two hours on 2 cores).
.PHONY: quickstart paper test install lint bench clean oracle viewer-check readme-images artifacts

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# PyPI has no pybullet wheel for Python 3.12, so pip builds one from source. Built in pip's isolated build
# environment it lacks numpy, and getCameraImage then returns Python tuples: a 240x320 depth frame costs
# about twice as long (benchmarks/bench_sim.py). So the wheel is built once per machine against numpy, kept
# in $(WHEELS), and installed before the rest; the install fails if the pybullet it installed has no numpy.
PYBULLET := pybullet==3.2.7
WHEELS ?= $(HOME)/.cache/erra-hub/wheels

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install "numpy>=2.0,<2.3" setuptools wheel
	@if ! ls $(WHEELS)/pybullet-3.2.7-*.whl >/dev/null 2>&1; then \
		echo "building $(PYBULLET) against numpy (once per machine, a few minutes) into $(WHEELS)"; \
		tmp=$$(mktemp -d) && \
		$(BIN)/pip wheel --no-build-isolation --no-deps --no-cache-dir "$(PYBULLET)" -w $$tmp && \
		mkdir -p $(WHEELS) && mv $$tmp/pybullet-*.whl $(WHEELS)/ && rm -rf $$tmp; \
	fi
	$(BIN)/pip install --force-reinstall --no-deps --no-index --find-links $(WHEELS) "$(PYBULLET)"
	$(BIN)/pip install -e ".[dev]"
	$(BIN)/python -c "import sys, pybullet; sys.exit(0 if pybullet.isNumpyEnabled() else \
		'pybullet has no numpy support: remove $(WHEELS)/pybullet-*.whl and run make install again')"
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

paper: $(STAMP)
	HF_HUB_OFFLINE=1 $(BIN)/erra-run recipes/paper_cpu.yaml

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
