# Two commands on a fresh machine: `make repro` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export DVC_NO_ANALYTICS := 1
export PYTHONUNBUFFERED := 1
# Stage commands call `python`: make it the project environment.
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: setup repro test test-all bench clean params

$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# The pinned CPU-friendly torch first: an unpinned torch pulls a multi-GB CUDA build.
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test,export]'
	touch $@

setup: $(VENV)/.installed

# params.yaml is checked before DVC runs anything: DVC itself runs no stage command with a name from it.
repro: setup
	$(BIN)/python -m uwdepth.config params.yaml
	$(BIN)/dvc repro

test: setup
	$(BIN)/python -m pytest -q

test-all: setup
	$(BIN)/python -m pytest -q -m "slow or not slow"

bench: setup
	$(BIN)/python -m uwdepth.tools.bench --out reports

clean:
	rm -rf data/raw data/splits data/cache data/models data/eval dvclive

# params.yaml is composed from conf/ (as `dvc exp run` composes it): run after editing conf/.
params: setup
	$(BIN)/python -c "from pathlib import Path; from dvc.utils.hydra import compose_and_dump; compose_and_dump('params.yaml', str(Path('conf').resolve()), None, 'config', '.', [])"
