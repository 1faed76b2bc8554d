"""The preprocess cache: split frames at training resolution, ready to memory-map.

Layout of a cache folder::

    manifest.json            sizes, scenes, intrinsics at training resolution, file checksums
    <split>/frames.npy       uint8 [N,H,W,3]  RGB
    <split>/prior.npy        float16 [N,H,W]  ULAP u of the un-augmented frame
    <split>/scene.npy        int16 [N]        index into manifest["scenes"]
    train/twin.npy           uint8 [N,H,W,3]  in-air twin (when the data has one)
    air/frames.npy           uint8 [N,H,W,3]  in-air scenes for the starts alone (the embedded
                                              twin rendered beside data that has none)
    train/homomorphic.npy    uint8 [V,N,H,W,3] pre-filtered copies, cutoffs in the manifest
    val/depth.npy            float32 [N,H,W]  ground truth in metres, 0 = none (when every val frame has
                                              it): the validation pass's metric; test depth stays out

The whole folder is written beside its target and renamed into place, and every
file's shape and SHA-256 are checked when the cache is opened, so a killed
preprocess can never leave a half-written entry that training would read.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from uwdepth.checksum import sha256_of
from uwdepth.config import HomomorphicConfig
from uwdepth.data import augment, layout
from uwdepth.data.physics import ulap_prior
from uwdepth.errors import UwdepthError

MANIFEST = "manifest.json"
VALIDATED_SPLIT = "val"  # the only split whose ground truth training may see


def _resize(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


def _resize_depth(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """depth: [H,W] metres, 0 = none. Nearest neighbour, so that no pixel mixes ground truth with
    its absence or depths across an edge."""
    return cv2.resize(depth.astype(np.float32), (width, height), interpolation=cv2.INTER_NEAREST)


def build_cache(scenes: list[layout.Scene], splits: dict[str, list[str]], out_dir: Path, width: int, height: int,
                *, homomorphic: HomomorphicConfig, seed: int = 0, progress: bool = True) -> dict:
    """Decode, validate and resize every split frame into out_dir (an empty folder).

    Returns the manifest. Frames whose depth map does not match their image are refused.
    """
    frames = {f.id: (scene, f) for scene in scenes for f in scene.frames}
    scene_names = [s.name for s in scenes]
    manifest = {"width": width, "height": height, "scenes": scene_names,
                "intrinsics": {s.name: s.intrinsics.scaled(width, height).to_dict() for s in scenes},
                "splits": {}, "files": {}}
    gaps = {s.name: s.frame_gap for s in scenes if s.frame_gap != 1}
    if gaps:  # written only where some scene has one, so that a cache without them stays as it was
        manifest["frame_gaps"] = gaps
    rng = np.random.default_rng(seed)
    for split, ids in splits.items():
        if not ids:
            continue
        missing = [i for i in ids if i not in frames]
        if missing:
            raise UwdepthError(f"split {split}: frame {missing[0]} is not in data/raw ({len(missing)} missing)")
        folder = out_dir / split
        folder.mkdir(parents=True)
        n = len(ids)
        rgb = np.lib.format.open_memmap(folder / "frames.npy", "w+", np.uint8, (n, height, width, 3))
        prior = np.lib.format.open_memmap(folder / "prior.npy", "w+", np.float16, (n, height, width))
        scene_index = np.zeros(n, np.int16)
        with_twin = split == "train" and all(frames[i][0].twin_root is not None for i in ids)
        twin = (np.lib.format.open_memmap(folder / "twin.npy", "w+", np.uint8, (n, height, width, 3))
                if with_twin else None)
        with_depth = split == VALIDATED_SPLIT and all(frames[i][1].depth is not None for i in ids)
        depth = (np.lib.format.open_memmap(folder / "depth.npy", "w+", np.float32, (n, height, width))
                 if with_depth else None)
        for k, fid in enumerate(tqdm(ids, desc=f"preprocess {split}", unit="frame", mininterval=2,
                                     disable=not progress)):
            scene, frame = frames[fid]
            image = layout.read_rgb(frame.image)
            if frame.depth is not None:
                gt = layout.read_depth(frame.depth, image.shape[:2])  # refuse bad ground truth here, once
                if depth is not None:
                    depth[k] = _resize_depth(gt, width, height)
            small = _resize(image, width, height)
            rgb[k] = small
            prior[k] = ulap_prior(small.astype(np.float32) / 255.0, channel_axis=-1)
            scene_index[k] = scene_names.index(scene.name)
            if twin is not None:
                twin[k] = _resize(layout.read_rgb(scene.twin_image(frame)), width, height)
        rgb.flush()
        prior.flush()
        del rgb, prior
        np.save(folder / "scene.npy", scene_index)
        for array in (twin, depth):
            if array is not None:
                array.flush()
        del twin, depth
        manifest["splits"][split] = {"ids": ids, "twin": with_twin}
        if split == "train" and homomorphic.variants:
            _write_homomorphic(folder, homomorphic, rng, manifest, progress)
    for path in sorted(out_dir.rglob("*.npy")):
        array = np.load(path, mmap_mode="r")
        manifest["files"][str(path.relative_to(out_dir))] = {
            "shape": list(array.shape), "dtype": str(array.dtype), "sha256": sha256_of(path)}
    (out_dir / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def _write_homomorphic(folder: Path, cfg: HomomorphicConfig, rng: np.random.Generator, manifest: dict,
                       progress: bool) -> None:
    frames = np.load(folder / "frames.npy", mmap_mode="r")
    n, h, w, _ = frames.shape
    cutoffs = augment.draw_cutoffs(rng, cfg.variants * n, cfg.variant, tuple(cfg.cutoff_range)).reshape(cfg.variants, n)
    out = np.lib.format.open_memmap(folder / "homomorphic.npy", "w+", np.uint8, (cfg.variants, n, h, w, 3))
    chunk = 64  # frames per FFT call: large enough to amortise, small enough for memory
    for v in tqdm(range(cfg.variants), desc="homomorphic", unit="variant", disable=not progress):
        for k in range(0, n, chunk):
            out[v, k:k + chunk] = augment.homomorphic_filter_batch(
                np.asarray(frames[k:k + chunk]), cutoffs[v, k:k + chunk], cfg.order, cfg.variant)
    out.flush()
    manifest["homomorphic"] = {"variant": cfg.variant, "order": cfg.order,
                               "cutoffs": np.round(cutoffs, 3).tolist()}


@dataclass
class SplitCache:
    """One split of an opened cache (arrays are read-only memory maps)."""

    ids: list[str]
    frames: np.ndarray  # [N,H,W,3] uint8
    prior: np.ndarray  # [N,H,W] float16
    scene: np.ndarray  # [N] int16
    twin: np.ndarray | None
    homomorphic: np.ndarray | None  # [V,N,H,W,3] uint8
    depth: np.ndarray | None = None  # [N,H,W] float32 metres, 0 = none (the val split only)


class Cache:
    """An opened, verified preprocess cache."""

    def __init__(self, root: str | Path, verify: bool = True) -> None:
        self.root = Path(root)
        path = self.root / MANIFEST
        try:
            self.manifest = json.loads(path.read_text())
        except OSError:
            raise UwdepthError(f"{path}: missing; run the preprocess stage first") from None
        except json.JSONDecodeError:
            raise UwdepthError(f"{path}: corrupt cache manifest; re-run the preprocess stage") from None
        if verify:
            self.verify()
        self.width, self.height = self.manifest["width"], self.manifest["height"]
        self.scenes: list[str] = self.manifest["scenes"]

    def verify(self) -> None:
        """Check every file's shape, dtype and checksum against the manifest."""
        for name, expected in self.manifest["files"].items():
            path = self.root / name
            try:
                array = np.load(path, mmap_mode="r")
            except (OSError, ValueError):
                raise UwdepthError(f"{path}: unreadable cache file; re-run the preprocess stage") from None
            if list(array.shape) != expected["shape"] or str(array.dtype) != expected["dtype"]:
                raise UwdepthError(f"{path}: cache file is {array.dtype}{list(array.shape)}, the manifest says "
                                   f"{expected['dtype']}{expected['shape']}; re-run the preprocess stage")
            if sha256_of(path) != expected["sha256"]:
                raise UwdepthError(f"{path}: cache file checksum mismatch; re-run the preprocess stage")

    def has(self, split: str) -> bool:
        return split in self.manifest["splits"]

    def split(self, split: str) -> SplitCache:
        if not self.has(split):
            raise UwdepthError(f"{self.root}: the cache has no {split} split")
        folder = self.root / split

        def load(name):
            path = folder / name
            return np.load(path, mmap_mode="r") if path.exists() else None

        return SplitCache(ids=self.manifest["splits"][split]["ids"], frames=load("frames.npy"),
                          prior=load("prior.npy"), scene=load("scene.npy"), twin=load("twin.npy"),
                          homomorphic=load("homomorphic.npy"), depth=load("depth.npy"))

    def has_in_air(self) -> bool:
        """Whether the in-air phase has frames: the training split's twin, or an air split."""
        return bool(self.manifest["splits"]["train"]["twin"]) or self.has(layout.AIR_SPLIT)

    def in_air(self) -> SplitCache:
        """What the in-air phase trains on: the training split with its twin as the frames, or, where
        the data has no twin, the air split (never homomorphic-filtered, either way)."""
        train = self.split("train")
        if train.twin is not None:
            return dataclasses.replace(train, frames=train.twin, twin=None, homomorphic=None)
        if self.has(layout.AIR_SPLIT):
            return self.split(layout.AIR_SPLIT)
        raise UwdepthError("in-air pretraining needs an in-air twin, which this dataset does not have "
                           "(data.embedded_twin: true renders the benchmark's beside it)")

    def frame_gaps(self) -> dict[str, int]:
        """Scene -> frames between a target and its sources, for scenes where that is not 1."""
        return dict(self.manifest.get("frame_gaps", {}))

    def K(self, scene: str | int) -> np.ndarray:
        """Intrinsics [3,3] of a scene at the cache's resolution."""
        name = self.scenes[scene] if isinstance(scene, (int, np.integer)) else scene
        return layout.intrinsics_from_dict(self.manifest["intrinsics"][name], str(self.root / MANIFEST)).matrix()
