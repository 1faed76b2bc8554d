"""Imported by DVC (through Hydra's plugin discovery) just before `dvc exp run` composes params.yaml
from conf/. See uwdepth.exp_run: hand edits are refused rather than dropped, and dry runs print."""

from pathlib import Path

from uwdepth.exp_run import on_exp_run

on_exp_run(root=Path(__file__).resolve().parents[1])
