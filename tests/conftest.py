import os
import re
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

REPO = Path(__file__).resolve().parents[1]


def write_flsea_scene(root: Path, scene: str, frames: int, size=(121, 76), seed=0, depth=True) -> Path:
    """A tiny scene in FLSea's published layout; returns the <scene>/<scene> folder."""
    import cv2

    rng = np.random.default_rng(seed)
    folder = root / "canyons" / scene / scene
    (folder / "imgs").mkdir(parents=True)
    if depth:
        (folder / "depth").mkdir()
    for k in range(frames):
        stem = f"{16_300_000_000_000_000 + k * 1000:017d}"
        cv2.imwrite(str(folder / "imgs" / f"{stem}.tiff"), rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))
        if depth:
            d = rng.uniform(0.5, 10, (size[1], size[0])).astype(np.float32)
            cv2.imwrite(str(folder / "depth" / f"{stem}_SeaErra_abs_depth.tif"), d)
    return folder


@pytest.fixture
def flsea_root(tmp_path):
    root = tmp_path / "FLSea"
    for i, scene in enumerate(["flatiron", "horse_canyon", "tiny_canyon", "u_canyon"]):
        write_flsea_scene(root, scene, frames=12, seed=i)
    return root


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory):
    """A rendered two-scene benchmark (10 frames each) cached at 64x32 with homomorphic copies."""
    from uwdepth.config import HomomorphicConfig, SyntheticConfig
    from uwdepth.data import cache, layout, sources

    root = tmp_path_factory.mktemp("tiny")
    raw = root / "raw"
    raw.mkdir()
    sources.build_synthetic(SyntheticConfig(scenes=2, frames=10, width=96, height=60), raw, progress=False)
    _, scenes = layout.load_dataset(raw)
    split = layout.split_scenes(scenes, test_frames=2, val_frames=1, train_only=[])
    cache.build_cache(scenes, split, root / "cache", 64, 32, homomorphic=HomomorphicConfig(variants=2), progress=False)
    return root


TINY_PARAMS = {
    "data": {"val_frames": 1, "synthetic": {"scenes": 2, "frames": 10, "width": 96, "height": 60}},
    "preprocess": {"width": 64, "height": 32},
    # init_from null: a tiny run trains its own start (the fixed start is the default size's)
    "train": {"steps": 2, "batch_size": 2, "log_every": 1, "checkpoint_every": 1, "lr_step": 1, "seeds": [0],
              "init_from": None},
    "pretrain": {"steps": 2, "lr_step": 1, "underwater_steps": 2, "underwater_lr_step": 1, "seeds": [0],
                 "checkpoint_every": 1},
    "augment": {"homomorphic": {"variants": 1}},
    "eval": {"test_frames": 3},
    "report": {"preview_frames": 2, "max_frame_gap": 2},
}


def merge(base: dict, override: dict) -> dict:
    for key, value in override.items():
        base[key] = merge(base.get(key, {}), value) if isinstance(value, dict) else value
    return base


# How Python prints a warning: "<file>:<line>: <Category>Warning: <message>".
PYTHON_WARNING = re.compile(r"^\S+:\d+: \w*Warning: .*$", re.M)


def run_cmd(args, cwd, timeout=900, check=True, env_extra=None, stderr=False):
    """Run a command with the project's environment; its stdout (with stderr after it if asked)."""
    import subprocess
    import sys

    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "TQDM_DISABLE": "1",
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", **(env_extra or {})}
    result = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    if check:
        assert result.returncode == 0, f"{args}: {result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result.stdout + result.stderr if stderr else result.stdout


def make_project(root: Path, overrides: dict | None = None, profiles: bool = False) -> tuple[Path, dict]:
    """A copy of the project (code, dvc.yaml, tiny params) as a fresh git + DVC repository; with
    profiles, also conf/ and Hydra switched on, so that `dvc exp run` composes params.yaml."""
    import shutil

    import yaml

    work = root / "project"
    work.mkdir(parents=True)
    items = ["dvc.yaml", "stages", "src", ".dvcignore", ".gitignore", "data/.gitignore",
             "reports/pilot",  # the report's dep: the committed pilot (of another setting than the tiny one)
             "starts"]  # pretrain's dep: the committed fixed start
    items += ["conf"] if profiles else []
    for item in items:
        source, target = REPO / item, work / item
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(source, target)
    params = merge(merge(yaml.safe_load((REPO / "params.yaml").read_text()), TINY_PARAMS), overrides or {})
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    run_cmd(["git", "init", "-q"], work)
    run_cmd(["git", "config", "user.email", "ci@example.com"], work)
    run_cmd(["git", "config", "user.name", "ci"], work)
    run_cmd(["dvc", "init", "-q"], work)
    run_cmd(["dvc", "config", "core.analytics", "false"], work)
    shutil.copytree(REPO / ".dvc" / "plots", work / ".dvc" / "plots")  # the overlay template dvc.yaml's plots name
    if profiles:
        run_cmd(["dvc", "config", "hydra.enabled", "true"], work)
    run_cmd(["git", "add", "-A"], work)
    run_cmd(["git", "commit", "-qm", "tiny project"], work)
    return work, params


def tiny_overrides(tree: dict = TINY_PARAMS, prefix: str = "") -> list[str]:
    """TINY_PARAMS as `-S key=value` arguments, for runs whose params.yaml Hydra composes."""
    args = []
    for key, value in tree.items():
        if isinstance(value, dict):
            args += tiny_overrides(value, f"{prefix}{key}.")
        else:
            text = "null" if value is None else str(value).lower() if isinstance(value, bool) else value
            args += ["-S", f"{prefix}{key}={text}"]
    return args
