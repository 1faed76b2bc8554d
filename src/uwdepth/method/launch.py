"""One run over several GPUs (or processes): a training stage hands itself to PyTorch's elastic
launcher, torchrun, whose ranks then run the same stage script and train every run together.

The stage that DVC starts (or that the other nodes start by hand) validates its params, then calls
:func:`launch_ranks`, which runs ``torch.distributed.run``'s own launcher in this process: it starts
``nproc_per_node`` copies of the stage script here, meets the other nodes at the rendezvous, and
returns when every rank has finished. Each rank finds WORLD_SIZE and RANK in its environment, and
:func:`uwdepth.method.train.train` joins the process group from them. Only rank 0 publishes the
stage's outputs (:func:`rank_outputs`); a rank's failure fails the stage in one line.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
from pathlib import Path
from typing import Iterator

from uwdepth.atomic import StagedOutputs, scratch_outputs, stage_outputs
from uwdepth.config import HardwareConfig
from uwdepth.errors import ConfigError, UwdepthError
from uwdepth.gpus import visible_gpus


def launched_world(environ: dict | None = None) -> int:
    """How many ranks train together when this process is one of torchrun's (1 otherwise)."""
    environ = os.environ if environ is None else environ
    return int(environ.get("WORLD_SIZE", 1))


def launched_rank(environ: dict | None = None) -> int:
    """This process's global rank under torchrun; 0 outside it."""
    environ = os.environ if environ is None else environ
    return int(environ.get("RANK", 0)) if launched_world(environ) > 1 else 0


def needs_launch(hardware: HardwareConfig, environ: dict | None = None) -> bool:
    """Whether this stage process must hand its runs to torchrun: the settings ask for several
    ranks and this process is not already one of them."""
    return hardware.ranks > 1 and launched_world(environ) == 1


def hand_to_ranks(hardware: HardwareConfig, script: Path, script_args: list[str], run_id: str,
                  cuda: bool = False) -> bool:
    """A training stage's act after resolving its device (uwdepth.device.claim_compute, which claims
    a queued experiment's GPU first): launch the stage's ranks through torchrun where the settings
    ask for several (see launch_ranks); cuda: the runs train on GPUs, one per rank on this node.
    True: the ranks have done the stage's work, nothing is left."""
    if not needs_launch(hardware):
        return False
    gpus = visible_gpus()
    if cuda and len(gpus) < hardware.nproc_per_node:
        raise ConfigError(f"params.yaml: hardware.nproc_per_node = {hardware.nproc_per_node} ranks need a GPU each, "
                          f"this node shows {len(gpus)} ({', '.join(gpus) or 'none'})")
    launch_ranks(hardware, script, script_args, run_id)
    return True


@contextlib.contextmanager
def rank_outputs() -> Iterator[StagedOutputs]:
    """Where a stage stages its outputs: rank 0 (and a process outside torchrun) publishes them
    together at the end (:func:`uwdepth.atomic.stage_outputs`); the other ranks' copies go to a
    scratch folder that is removed, so no two ranks write one output."""
    with (stage_outputs() if launched_rank() == 0 else scratch_outputs()) as outputs:
        yield outputs


def torchrun_arguments(hardware: HardwareConfig, script: Path, script_args: list[str], run_id: str) -> list[str]:
    """torchrun's command line for the stage script: the ranks per node, the nodes and the c10d
    rendezvous (on one node a free local port, as torchrun --standalone picks)."""
    return ["--nnodes", str(hardware.nnodes), "--nproc_per_node", str(hardware.nproc_per_node),
            "--rdzv_backend", "c10d", "--rdzv_endpoint", hardware.rdzv_endpoint or "localhost:0",
            "--rdzv_id", re.sub(r"[^A-Za-z0-9_-]", "-", run_id), "--max_restarts", "0",
            str(script), *script_args]


def launch_ranks(hardware: HardwareConfig, script: Path, script_args: list[str], run_id: str,
                 cores: int | None = None) -> None:
    """Run the stage script as this node's ranks through torchrun, waiting for all of them (and, by
    torchrun's exit barrier, for the other nodes). run_id: the same on every node (the stage's name).
    Each rank gets this node's cores shared out (OMP_NUM_THREADS, unless set). A failed rank raises
    UwdepthError naming it; the rank's own message is printed above it by the rank itself."""
    from torch.distributed import run as torchrun
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.elastic.rendezvous.api import RendezvousError
    from torch.distributed.launcher.api import elastic_launch

    cores = cores or len(os.sched_getaffinity(0)) or 1
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, cores // hardware.nproc_per_node)))
    config, command, command_args = torchrun.config_from_args(
        torchrun.parse_args(torchrun_arguments(hardware, script, script_args, run_id)))
    logging.getLogger("torch.distributed.elastic").setLevel(logging.CRITICAL)  # the one line below says it
    try:
        elastic_launch(config, command)(*command_args)
    except ChildFailedError as err:
        rank, failure = err.get_first_failure()
        raise UwdepthError(f"{run_id}: rank {rank} of {hardware.ranks} failed with exit code {failure.exitcode} "
                           "(its own error is above); nothing was published") from None
    except (RendezvousError, RuntimeError, OSError) as err:  # a node that never came, a port in use
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise UwdepthError(f"{run_id}: the ranks could not meet at {hardware.rdzv_endpoint or 'a local port'} "
                           f"({type(err).__name__}: {first}); nothing was published") from None
