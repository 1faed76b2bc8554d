# Two commands on a fresh machine: `make repro` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export DVC_NO_ANALYTICS := 1
export PYTHONUNBUFFERED := 1
# Stage commands call `python`: make it the project environment.
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: setup repro test test-all bench gpu-check clean params pilot parity footage-trial choices start

# torch first, pinned: an unpinned torch pulls a multi-GB CUDA build. TORCH_INDEX picks the wheel
# index: empty uses pip's own configuration (here, the CPU build); elsewhere name PyTorch's CPU or
# CUDA index, e.g. `make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu` (docs/setup.md).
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

# The protocol's choices, each made on the val split by the rule in src/uwdepth/evaluation/choices.py
# (reports/choices.md): the in-air ones make the start, the fine-tune ones train from it, so the
# order is `make choices PHASE=in_air`, `make start`, `make choices PHASE=fine_tune`.
PHASE ?= in_air
choices: setup
	$(BIN)/python -m uwdepth.config params.yaml
	$(BIN)/dvc repro preprocess
	$(BIN)/python stages/choices.py --phase $(PHASE)

# The fixed start every row and seed fine-tunes from (train.init_from: starts/inair, committed with
# its provenance): the in-air recipe at START_SEED, the seed docs/preregistration.md names.
# `make repro` never retrains it.
START_SEED ?= 7
start: setup
	$(BIN)/python -m uwdepth.config params.yaml
	$(BIN)/dvc repro preprocess
	$(BIN)/python stages/start.py --seed $(START_SEED)

# The learning-curve pilot that fixes the rows' steps and seeds
# (docs/results.md#how-many-steps-and-seeds-a-pilot-before-any-verdict): the baseline alone at a
# constant rate from the fixed start (or, without one, from the starts pretrain trains), then the
# seeds the power rule asks for; writes reports/pilot/, which the report draws.
pilot: setup
	$(BIN)/python -m uwdepth.config params.yaml
	$(BIN)/dvc repro pretrain
	$(BIN)/python stages/pilot.py

# Quality parity with Monodepth2's own training step (reports/parity.md): the baseline recipe at full
# width, both codes from the same weights on the same batches; PARITY_STEPS per seed
# (docs/results.md#quality-parity-with-the-original-code).
# First the two steps side by side for PARITY_LOCKSTEP steps (reports/parity_lockstep.md).
PARITY_STEPS ?= 600
PARITY_SEEDS ?= 0 1
PARITY_LOCKSTEP ?= 300
parity: $(VENV)/.installed-test
	$(BIN)/dvc repro preprocess
	$(BIN)/python -m uwdepth.tools.parity --lockstep $(PARITY_LOCKSTEP) --steps $(PARITY_STEPS) --seeds $(PARITY_SEEDS)

# Own footage on rendered dives unlike the benchmark (reports/footage_trial.md): the README's footage
# command (README.md#your-own-footage) on each, its start and published model scored on the dive's
# ground truth.
footage-trial: setup
	$(BIN)/python -m uwdepth.tools.footage_trial

bench: $(VENV)/.installed-test
	$(BIN)/python -m uwdepth.tools.bench --out reports

# A few minutes on a CUDA GPU (docs/gpus.md): the step in fp32 and bf16 at the default size and the
# paper's 640x480, the loader, a kill and resume, the claimed GPU, and (where DVC is installed) the
# pipeline with hardware=gpu at a tenth of its steps; reports/bench_gpu.{md,json}, written as it goes.
# A GPU machine's own python, where it holds torch, runs it as it is (no .venv, no network).
# Without a GPU: one line, nothing written.
GPU_CHECK := -m uwdepth.tools.gpu_check --out reports
gpu-check:
	@if $(PYTHON) -c "import torch, cv2, yaml, tqdm; assert tuple(map(int, torch.__version__.split('.')[:2])) >= (2, 6)" 2>/dev/null; then \
	  PYTHONPATH=src $(PYTHON) $(GPU_CHECK); \
	else $(MAKE) --no-print-directory $(VENV)/.installed-test && $(BIN)/python $(GPU_CHECK); fi

clean:
	rm -rf data/raw data/splits data/cache data/models data/eval dvclive

# params.yaml is composed from conf/ (as `dvc exp run` composes it): run after editing conf/.
# It refuses to drop hand edits made to params.yaml; FORCE=1 drops them.
params: setup
	$(BIN)/python -m uwdepth.tools.exp_run --compose $(if $(FORCE),--force)
