# morphquad — every target sets up .venv first, so each works on a fresh machine.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: setup test test-fast demo figures bench robustness browser clean

# The panel's browser test drives Debian's chromium (Playwright cannot fetch a browser here).
CHROMIUM := /usr/bin/chromium
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

browser:
	@test -x $(CHROMIUM) || { echo "installing Debian's chromium for the panel test"; \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q chromium; }

test: $(STAMP) browser
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" $(PYTEST_ARGS)

# The simulated vehicle in real time, the companion daemon and the panel (http://127.0.0.1:8080);
# Ctrl-C stops all three. Fly the four experiments from the panel's mission chooser.
demo: $(STAMP)
	$(BIN)/mq-sim stack

# The four experiments flown in-process, with their figures under artifacts/figures.
figures: $(STAMP)
	$(BIN)/mq-sim demo

bench: $(STAMP)
	$(BIN)/python tests/bench/run.py

# Issue 11: the Monte Carlo campaign (N draws per case over the four experiments and the step
# suite) and the step suite on the nominal airframe; tables, JSON and figures under artifacts/robustness.
ROBUSTNESS_ARGS ?= --n 50 --jobs 2
robustness: $(STAMP)
	$(BIN)/mq-sim robustness --suite --jobs 2 --out artifacts/robustness; \
	$(BIN)/mq-sim robustness $(ROBUSTNESS_ARGS) --out artifacts/robustness

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis artifacts
