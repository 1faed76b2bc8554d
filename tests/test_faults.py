"""Faults a long run meets: half-written files and concurrent experiments (kills: test_kill.py)."""

import json
import time

import numpy as np
import pytest

from conftest import make_project, run_cmd
from uwdepth.data.cache import Cache
from uwdepth.errors import UwdepthError


def test_corrupt_cache_file_is_refused(tiny_cache, tmp_path):
    import shutil

    copy = tmp_path / "cache"
    shutil.copytree(tiny_cache / "cache", copy)
    frames = copy / "train" / "frames.npy"
    blob = bytearray(frames.read_bytes())
    blob[-10] ^= 0xFF  # one flipped byte, shape and dtype unchanged
    frames.write_bytes(bytes(blob))
    with pytest.raises(UwdepthError, match="frames.npy: cache file checksum mismatch"):
        Cache(copy)
    np.save(frames, np.zeros((2, 2), np.uint8))
    with pytest.raises(UwdepthError, match="frames.npy: cache file is uint8\\[2, 2\\]"):
        Cache(copy)


@pytest.mark.slow
def test_two_queued_experiments_run_at_once(tmp_path):
    work, _ = make_project(tmp_path)
    run_cmd(["dvc", "repro"], work)
    run_cmd(["git", "add", "-A"], work)
    run_cmd(["git", "commit", "-qm", "baseline run"], work)
    for alpha in ("0.0", "1.0"):  # pure SSIM against pure L1: two steps of each must end apart
        run_cmd(["dvc", "exp", "run", "--queue", "-S", f"ablations.full.loss.alpha={alpha}"], work)
    run_cmd(["dvc", "queue", "start", "-j", "2"], work)
    deadline = time.time() + 900
    while "Running" in run_cmd(["dvc", "queue", "status"], work) or "Queued" in run_cmd(["dvc", "queue", "status"], work):
        assert time.time() < deadline
        time.sleep(3)
    shown = json.loads(run_cmd(["dvc", "exp", "show", "--json"], work))
    values = []
    for commit in shown:
        for exp in commit.get("experiments") or []:
            for rev in exp.get("revs", []):
                data = rev.get("data", {})
                metrics = data.get("metrics", {}).get("reports/metrics/rows/full.json", {}).get("data", {})
                if metrics:
                    values.append(metrics)
    assert len(values) == 2 and values[0] != values[1]
    assert "up to date" in run_cmd(["dvc", "status"], work) or run_cmd(["dvc", "status"], work).strip() == ""
