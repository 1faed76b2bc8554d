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


def git_commit(root: Path = Path(".")) -> str | None:
    """The commit the code is at (short), "+changes" when the code or params differ from it (src/,
    stages/, conf/, dvc.yaml, params.yaml); None without git."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "src", "stages", "conf",
                                "dvc.yaml", "params.yaml"], cwd=root, capture_output=True, text=True)
    except OSError:
        return None
    if head.returncode != 0:
        return None
    return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")


def recorded_hash(output: str, lock: Path = Path("dvc.lock")) -> str | None:
    """The md5 DVC recorded for an output (e.g. data/raw) in dvc.lock; None where it has none. Under
    `dvc repro` a stage's entry is written as soon as it finishes, so later stages read it current."""
    import yaml

    try:
        stages = yaml.safe_load(lock.read_text()).get("stages", {})
    except (OSError, yaml.YAMLError, AttributeError):
        return None
    for stage in stages.values():
        for out in stage.get("outs", []) if isinstance(stage, dict) else []:
            if isinstance(out, dict) and out.get("path") == output:
                return out.get("md5")
    return None


def describe_run() -> dict:
    """Which run a report is: the commit, the machine (describe_machine), the data/raw it read and the
    commit that last changed docs/preregistration.md (None without git or without the file)."""
    return {"commit": git_commit(), **describe_machine(), "data_raw_md5": recorded_hash("data/raw"),
            "preregistration": last_commit_of(Path("docs/preregistration.md"))}


def last_commit_of(path: Path) -> str | None:
    """The short commit that last changed path, or None where git does not know it."""
    import subprocess

    try:
        done = subprocess.run(["git", "log", "-1", "--format=%h", "--", str(path)], capture_output=True, text=True)
    except OSError:
        return None
    return done.stdout.strip() or None
