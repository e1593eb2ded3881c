# contrastalign: every target installs what it needs first.
#   make demo   train + evaluate the demo preset on the embedded synthetic world (CPU, < 10 min)
#   make test   the default test suite
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# The local CPU wheel of PyTorch. A loose `torch` pulls a multi-GB CUDA build: keep this pin.
TORCH_PIN := torch==2.13.0
NAME ?= robustness
DEMO_ARGS ?=

.PHONY: install test test-slow demo lint parity bench sweep report clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q $(TORCH_PIN)
	$(PIP) install -q -e ".[dev,launchers]"
	$(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true
	touch $@

test: install
	$(PY) -m pytest -q -m "not slow"

test-slow: install
	$(PY) -m pytest -q -m slow

demo: install
	$(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true
	$(VENV)/bin/contrastalign-train $(DEMO_ARGS)

lint: install
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

parity: install
	bash tools/parity/run.sh

bench: install
	$(PY) benchmarks/run_all.py

sweep: install
	$(VENV)/bin/contrastalign-train -cd sweeps -cn $(NAME)

clean:
	rm -rf $(VENV) .venv-devkit build dist src/*.egg-info .pytest_cache .hypothesis
