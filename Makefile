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
# Where pip finds that torch. Empty: pip's own configuration (here, the local wheel). On an
# ordinary Linux machine PyPI's torch==2.13.0 is a CUDA build; for the CPU build:
#   make install TORCH_INDEX=https://download.pytorch.org/whl/cpu
TORCH_INDEX ?=
NAME ?= robustness
DEMO_ARGS ?=
# make sweep: stage 1, the LiDAR-only model (sweeps/lidar_pretrain.yaml) under $(PRETRAIN_DIR),
# shared by every sweep and skipped when its checkpoint exists (delete it after changing the
# bench preset); stage 2, sweeps/$(NAME).yaml from that checkpoint, under $(SWEEP_DIR).
# ARGS go to stage 2, e.g. ARGS='hydra/launcher=joblib hydra.launcher.n_jobs=2'; PRETRAIN_ARGS to
# stage 1 (a data seed must be given to both: PRETRAIN_ARGS=data.seed=100 ARGS=data.seed=100).
PRETRAIN_DIR ?= multirun/lidar_pretrain
SWEEP_DIR ?= multirun/$(NAME)
ARGS ?=
PRETRAIN_ARGS ?=
PRETRAIN_CKPT := $(PRETRAIN_DIR)/0/checkpoints/last.pt

.PHONY: install test test-slow demo lint parity bench sweep report clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q $(TORCH_PIN)$(if $(TORCH_INDEX), --index-url $(TORCH_INDEX))
	$(PIP) install -q -e ".[dev,launchers]"
	$(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true
	touch $@

# The default suite runs on every core (pytest-xdist), whole files per worker so that each
# module-scoped fixture is built once; tests/conftest.py gives each worker its share of threads.
# Pass XDIST=0 to run it in one process (e.g. to read a traceback in order).
XDIST ?= auto
test: install
	$(PY) -m pytest -q -m "not slow" $(if $(filter 0,$(XDIST)),,-n $(XDIST) --dist loadfile)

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
	@test -f sweeps/$(NAME).yaml || { echo "make sweep: no sweep named '$(NAME)'; choose one of: $$(cd sweeps && ls *.yaml | sed 's/\.yaml$$//' | grep -v lidar_pretrain | tr '\n' ' ')" >&2; exit 2; }
	@if [ -f $(PRETRAIN_CKPT) ]; then echo "stage 1: reusing $(PRETRAIN_CKPT)"; else \
		$(VENV)/bin/contrastalign-train -cd sweeps -cn lidar_pretrain hydra.sweep.dir=$(PRETRAIN_DIR) $(PRETRAIN_ARGS); fi
	$(VENV)/bin/contrastalign-train -cd sweeps -cn $(NAME) trainer.init_from=$(PRETRAIN_CKPT) hydra.sweep.dir=$(SWEEP_DIR) $(ARGS)

clean:
	rm -rf $(VENV) .venv-devkit build dist src/*.egg-info .pytest_cache .hypothesis
