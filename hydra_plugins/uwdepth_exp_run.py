"""Imported by DVC (through Hydra's plugin discovery) just before `dvc exp run` composes params.yaml
from conf/. See uwdepth.tools.exp_run: hand edits are refused rather than dropped, and dry runs
print. Stages that compose conf/ for their hand-edit warning load this module too; outside `dvc exp
run` it does nothing, so it is not among their deps."""

from pathlib import Path

try:
    from uwdepth.tools.exp_run import on_exp_run
except ImportError as err:  # DVC from another environment: refuse rather than drop edits unchecked
    import sys

    if "exp" in sys.argv or "experiments" in sys.argv:
        from dvc.exceptions import DvcException

        raise DvcException(f"cannot check params.yaml for hand edits: this dvc's Python cannot import uwdepth "
                           f"({err}); run the project's own dvc (.venv/bin/dvc), or dvc exp run --no-hydra") from None
else:
    on_exp_run(root=Path(__file__).resolve().parents[1])
