"""Which machine a measurement ran on: the CPU's model name, cores, torch's version and threads (and
the GPU's name where there is one), for every report that gives a time or a trained number."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_name() -> str:
    """The processor's model name (Linux's /proc/cpuinfo), else what the platform module knows."""
    try:
        return next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def describe_machine() -> dict:
    """{"cores", "cpu", "torch", "threads"} and "gpu" where CUDA sees one."""
    import torch

    info = {"cores": os.cpu_count(), "cpu": cpu_name(), "torch": torch.__version__, "threads": torch.get_num_threads()}
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info
