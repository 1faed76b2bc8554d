"""An unpaired RGB-D set for UW-Net: a user's folder (an NYU-style export) or the benchmark's in-air twin.

A folder holds ``rgb/<stem>.<png|jpg|jpeg|tif|tiff>`` and ``depth/<stem>.<png|npy|tif|tiff>``,
paired by stem. Depth is stored in any unit; ``depth_scale`` converts it to metres (0.001 for
16-bit millimetre PNGs). 0 marks pixels without depth. Every pair is checked: both files
readable, the same size, depth finite and non-negative.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from uwdepth.data import layout
from uwdepth.errors import UwdepthError

DEPTH_EXTENSIONS = (".png", ".npy", ".tif", ".tiff")


def _by_stem(folder: Path, extensions: tuple[str, ...], what: str) -> dict[str, Path]:
    if not folder.is_dir():
        raise UwdepthError(f"{folder}: missing {what} folder (an RGB-D set holds rgb/ and depth/)")
    found: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() not in extensions:
            continue
        if path.stem in found:
            raise UwdepthError(f"{path}: two {what} files share the name {path.stem!r}")
        found[path.stem] = path
    if not found:
        raise UwdepthError(f"{folder}: no {what} files ({', '.join(extensions)})")
    return found


def read_depth_file(path: Path, depth_scale: float) -> np.ndarray:
    """A depth map in metres [H,W] float32 from .npy, a 16-bit PNG or a float TIFF."""
    layout.require_nonempty(path, "depth map")
    if path.suffix.lower() == ".npy":
        depth = layout.read_depth_array(path)
    else:
        depth = layout.decode_image(path, cv2.IMREAD_UNCHANGED, "depth map", floats=True)
        if depth is None:
            raise UwdepthError(f"{layout.shown(path)}: cannot decode depth map")
    if depth.ndim != 2 or depth.dtype.kind not in "uif":
        raise UwdepthError(f"{layout.shown(path)}: expected a single-channel numeric depth map, got {depth.dtype} "
                           f"with shape {depth.shape}")
    depth = depth.astype(np.float64) * depth_scale
    if not np.isfinite(depth).all():
        raise UwdepthError(f"{layout.shown(path)}: depth map contains NaN or inf")
    if (depth < 0).any():
        raise UwdepthError(f"{layout.shown(path)}: depth map contains negative values")
    return depth.astype(np.float32)


def read_rgbd_folder(root: str | Path, depth_scale: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Every RGB-D pair of a folder, resized to width x height.
    Returns (rgb [M,height,width,3] uint8, depth [M,height,width] float32 metres)."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise UwdepthError(f"{root}: RGB-D folder not found (uwnet.rgbd.path)")
    images = _by_stem(root / "rgb", layout.IMAGE_EXTENSIONS, "rgb")
    depths = _by_stem(root / "depth", DEPTH_EXTENSIONS, "depth")
    unpaired = sorted(set(images) ^ set(depths))
    if unpaired:
        path = images.get(unpaired[0]) or depths[unpaired[0]]
        raise UwdepthError(f"{layout.shown(path)}: has no {'depth map' if unpaired[0] in images else 'image'} "
                           f"({len(unpaired)} unpaired files in {root})")
    rgbs, maps = [], []
    for stem, image_path in images.items():
        rgb = layout.read_rgb(image_path)
        depth = read_depth_file(depths[stem], depth_scale)
        if depth.shape != rgb.shape[:2]:
            raise UwdepthError(f"{layout.shown(depths[stem])}: depth map is {depth.shape[1]}x{depth.shape[0]}, its "
                               f"image is {rgb.shape[1]}x{rgb.shape[0]}")
        rgbs.append(cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA))
        maps.append(cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST))
    return np.stack(rgbs), np.stack(maps)


def twin_rgbd(scenes: list[layout.Scene], names: list[str], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The benchmark's in-air twin of the named scenes with their rendered depth (the embedded
    stand-in for a terrestrial RGB-D set). Returns arrays as :func:`read_rgbd_folder`."""
    chosen = [s for s in scenes if s.name in names]
    if not chosen or any(s.twin_root is None or not s.has_depth for s in chosen):
        raise UwdepthError(f"scenes {', '.join(names) or '(none)'}: no in-air twin with depth to serve as the RGB-D "
                           "set; set uwnet.rgbd.path to an RGB-D folder")
    rgbs, maps = [], []
    for scene in chosen:
        for frame in scene.frames:
            rgbs.append(cv2.resize(layout.read_rgb(scene.twin_image(frame)), (width, height), interpolation=cv2.INTER_AREA))
            maps.append(cv2.resize(layout.read_depth(frame.depth), (width, height), interpolation=cv2.INTER_NEAREST))
    return np.stack(rgbs), np.stack(maps)
