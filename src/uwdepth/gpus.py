"""Which GPUs a process may use: the ones visible to it, and one claimed for itself among processes
that share a node (queued experiments, `dvc queue start -j <GPUs>`).

A GPU is named by what CUDA_VISIBLE_DEVICES holds for it (an index or a UUID). Nothing here touches
torch's CUDA state: CUDA reads CUDA_VISIBLE_DEVICES once, when it initialises, and torch caches its
device count on first use, so a process's GPU must be chosen before either happens.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from uwdepth.errors import UwdepthError

LOCK_POLL_S = 1.0  # how often a stage waiting for a GPU looks again
_held: list[int] = []  # the claimed GPU's lock, open for the process's life: the kernel drops it at exit


DRIVER_GPUS = Path("/proc/driver/nvidia/gpus")  # one folder per card on the host, named by its PCI bus id
DEVICE_NODES = Path("/dev")  # /dev/nvidia<N>: the cards a container was given


def visible_gpus(environ: dict | None = None) -> list[str]:
    """The GPUs this process may use: CUDA_VISIBLE_DEVICES where it is set, else every GPU
    nvidia-smi lists, else (a container without nvidia-smi) the cards whose device node the
    container has, or every card the driver shows, numbered in PCI bus order as nvidia-smi and
    CUDA_DEVICE_ORDER=PCI_BUS_ID number them. MIG instances are named only by CUDA_VISIBLE_DEVICES."""
    environ = os.environ if environ is None else environ
    if "CUDA_VISIBLE_DEVICES" in environ:
        return [name.strip() for name in environ["CUDA_VISIBLE_DEVICES"].split(",") if name.strip()]
    listed = [line.split(",")[0].strip() for line in nvidia_smi("index").splitlines() if line.strip()]
    if listed:
        return listed
    try:
        nodes = [entry for entry in DEVICE_NODES.iterdir() if re.fullmatch(r"nvidia\d+", entry.name)]
        cards = nodes or [entry for entry in DRIVER_GPUS.iterdir() if entry.is_dir()]
    except OSError:
        return []
    return [str(k) for k in range(len(cards))]


def nvidia_smi(fields: str) -> str:
    """nvidia-smi's CSV answer (no header, no units) for the query fields, or "" without a working one."""
    if shutil.which("nvidia-smi") is None:
        return ""
    try:
        result = subprocess.run(["nvidia-smi", f"--query-gpu={fields}", "--format=csv,noheader,nounits"],
                                capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return result.stdout if result.returncode == 0 else ""


def lock_path(folder: Path, gpu: str) -> Path:
    """The lock file of one GPU in the shared folder (a UUID's odd characters made safe)."""
    return Path(folder) / f"gpu-{re.sub(r'[^A-Za-z0-9_-]', '_', gpu)}.lock"


def try_lock(path: Path) -> int | None:
    """An open descriptor holding an exclusive lock on path, or None when another process holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def claim_gpu(folder: str | Path | None, environ: dict | None = None, wait_s: float | None = None) -> str | None:
    """Take the first free GPU among the visible ones, by its lock file in ``folder``, and make it the
    only one this process sees (CUDA_VISIBLE_DEVICES). Waits while every GPU is taken (wait_s:
    at most that long, then UwdepthError). The lock is held until the process exits. None: folder
    is None, nothing claimed. Call before anything asks torch about CUDA."""
    if folder is None:
        return None
    environ = os.environ if environ is None else environ
    gpus = visible_gpus(environ)
    if not gpus:
        raise UwdepthError(f"hardware.gpu_locks is {folder} but this machine shows no GPU (CUDA_VISIBLE_DEVICES "
                           "is empty or nvidia-smi lists none)")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    start, told = time.monotonic(), False
    while True:
        for gpu in gpus:
            fd = try_lock(lock_path(folder, gpu))
            if fd is not None:
                _held.append(fd)
                environ["CUDA_VISIBLE_DEVICES"] = gpu
                return gpu
        if wait_s is not None and time.monotonic() - start > wait_s:
            raise UwdepthError(f"every GPU of {', '.join(gpus)} stayed taken in {folder} for {wait_s:g} s")
        if not told:
            print(f"waiting for a free GPU: {', '.join(gpus)} are all taken ({folder})", file=sys.stderr)
            told = True
        time.sleep(LOCK_POLL_S)
