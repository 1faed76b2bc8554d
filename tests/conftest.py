import os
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
    from uwdepth import cache, data, sources
    from uwdepth.config import HomomorphicConfig, SyntheticConfig

    root = tmp_path_factory.mktemp("tiny")
    raw = root / "raw"
    raw.mkdir()
    sources.build_synthetic(SyntheticConfig(scenes=2, frames=10, width=96, height=60), raw, progress=False)
    _, scenes = data.load_dataset(raw)
    split = data.split_scenes(scenes, test_frames=2, val_frames=1, train_only=[])
    cache.build_cache(scenes, split, root / "cache", 64, 32, HomomorphicConfig(variants=2), progress=False)
    return root
