"""End to end: the real `dvc` command runs the whole pipeline on a tiny configuration."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from conftest import REPO

TINY = {
    "data": {"val_frames": 1, "synthetic": {"scenes": 2, "frames": 10, "width": 96, "height": 60}},
    "preprocess": {"width": 64, "height": 32},
    "train": {"steps": 2, "batch_size": 2, "log_every": 1, "checkpoint_every": 1},
    "pretrain": {"steps": 2},
    "augment": {"homomorphic": {"variants": 1}},
    "eval": {"test_frames": 3},
    "report": {"preview_frames": 2, "max_frame_gap": 2},
}


def _merge(base: dict, override: dict) -> dict:
    for key, value in override.items():
        base[key] = _merge(base.get(key, {}), value) if isinstance(value, dict) else value
    return base


def _run(args, cwd, timeout=900):
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "TQDM_DISABLE": "1",
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    result = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert result.returncode == 0, f"{args}: {result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result.stdout


def test_dvc_pipeline_end_to_end(tmp_path):
    work = tmp_path / "project"
    work.mkdir()
    for item in ("dvc.yaml", "stages", "src", ".dvcignore", ".gitignore", "data/.gitignore"):
        source = REPO / item
        target = work / item
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(source, target)
    params = _merge(yaml.safe_load((REPO / "params.yaml").read_text()), TINY)
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _run(["git", "init", "-q"], work)
    _run(["git", "config", "user.email", "ci@example.com"], work)
    _run(["git", "config", "user.name", "ci"], work)
    _run(["dvc", "init", "-q"], work)
    _run(["dvc", "config", "core.analytics", "false"], work)

    _run(["git", "add", "-A"], work)
    _run(["git", "commit", "-qm", "tiny project"], work)

    dag = _run(["dvc", "dag"], work)
    for stage in ("download_split", "preprocess", "pretrain", "train@full", "evaluate@full", "report"):
        assert stage in dag
    _run(["dvc", "repro"], work)
    table = (work / "reports" / "ablation.md").read_text()
    for name in params["ablations"]:
        assert f"| {name} |" in table
    assert "ULAP prior" in table and "UW-Net" in table
    metrics = json.loads((work / "reports" / "metrics.json").read_text())
    assert set(metrics) == set(params["ablations"]) and "bg_error" in metrics["full"]
    for figure in ("qualitative", "lvw", "homomorphic", "ulap_scatter", "background_masks", "frame_gap",
                   "training_curves"):
        assert (work / "reports" / "figures" / f"{figure}.png").stat().st_size > 1000
    shown = _run(["dvc", "metrics", "show"], work)
    assert "reports/metrics.json" in shown and "full.abs_rel" in shown

    assert "Data and pipelines are up to date" in _run(["dvc", "repro"], work)
    _run(["git", "add", "-A"], work)
    _run(["git", "commit", "-qm", "tiny run"], work)

    params["ablations"]["full"]["alpha"] = 0.05
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = _run(["dvc", "status"], work)
    assert "train@full" in status and "train@baseline" not in status and "pretrain" not in status
    rerun = _run(["dvc", "repro"], work)
    ran = {line.split("'")[1] for line in rerun.splitlines() if line.startswith("Running stage")}
    assert ran == {"train@full", "evaluate@full", "report"}, ran
    diff = _run(["dvc", "metrics", "diff", "--all"], work)
    assert "reports/metrics.json" in diff and "full.abs_rel" in diff and "baseline.abs_rel" in diff
