# Two commands on a fresh machine: `make repro` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export DVC_NO_ANALYTICS := 1
export PYTHONUNBUFFERED := 1
# Stage commands call `python`: make it the project environment.
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: setup repro test test-all bench gpu-check clean params pilot parity footage-trial

# torch first, pinned: an unpinned torch pulls a multi-GB CUDA build. TORCH_INDEX picks the wheel
# index: empty uses pip's own configuration (here, the CPU build); elsewhere name PyTorch's CPU or
# CUDA index, e.g. `make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu` (README: set-up).
TORCH_VERSION ?= 2.13.0
TORCH_INDEX ?=
TORCH_FROM := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX),)

$(VENV)/.torch:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install -q $(TORCH_FROM) torch==$(TORCH_VERSION)
	touch $@

# The pipeline's runtime (make repro) and, on top, what the tests need (make test).
$(VENV)/.installed: pyproject.toml $(VENV)/.torch
	$(BIN)/pip install -q -e '.[pipeline]'
	$(BIN)/python -c "import torch; print('torch', torch.__version__, 'CUDA', torch.version.cuda or 'none')"
	touch $@

$(VENV)/.installed-test: pyproject.toml $(VENV)/.installed
	$(BIN)/pip install -q -e '.[pipeline,export,test]'
	touch $@

setup: $(VENV)/.installed

repro: setup
	$(BIN)/python -m uwdepth.config params.yaml
	$(BIN)/dvc repro

test: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q

test-all: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q -m "slow or not slow"

# The learning-curve pilot that fixes the rows' steps (README: the protocol): the starts, then the
# baseline alone at a constant rate; writes reports/pilot/, which the report draws.
pilot: setup
	$(BIN)/python -m uwdepth.config params.yaml
	$(BIN)/dvc repro pretrain
	$(BIN)/python stages/pilot.py

# Quality parity with Monodepth2's own training step (reports/parity.md): the baseline recipe at full
# width, both codes from the same weights on the same batches; PARITY_STEPS per seed (README: quality parity).
PARITY_STEPS ?= 600
PARITY_SEEDS ?= 0 1
parity: $(VENV)/.installed-test
	$(BIN)/dvc repro preprocess
	$(BIN)/python -m uwdepth.tools.parity --steps $(PARITY_STEPS) --seeds $(PARITY_SEEDS)

# Own footage on rendered dives unlike the benchmark (reports/footage_trial.md): the README's footage
# command on each, its start and published model scored on the dive's ground truth (README: own footage).
footage-trial: setup
	$(BIN)/python -m uwdepth.tools.footage_trial

bench: $(VENV)/.installed-test
	$(BIN)/python -m uwdepth.tools.bench --out reports

# A few minutes on a CUDA GPU (docs/gpus.md): the step in fp32 and bf16, the paper configuration at
# 640x480, the default pipeline with hardware=gpu at a tenth of its steps; reports/bench_gpu.md.
# Without a GPU: one line, nothing written.
gpu-check: $(VENV)/.installed-test
	$(BIN)/python -m uwdepth.tools.gpu_check --out reports

clean:
	rm -rf data/raw data/splits data/cache data/models data/eval dvclive

# params.yaml is composed from conf/ (as `dvc exp run` composes it): run after editing conf/.
# It refuses to drop hand edits made to params.yaml; FORCE=1 drops them.
params: setup
	$(BIN)/python -m uwdepth.tools.exp_run --compose $(if $(FORCE),--force)
