"""Where frames come from: the embedded benchmark, real FLSea, or a user's footage.

Each builder fills an empty raw folder in the layout of :mod:`uwdepth.data` and
describes it in ``dataset.yaml``; the download_split stage then splits it.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import re
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from uwdepth.config import FlseaConfig, FolderConfig, SyntheticConfig
from uwdepth.data import layout, synthetic
from uwdepth.data.layout import Intrinsics
from uwdepth.data.motion import auto_step
from uwdepth.errors import UwdepthError

SYNTHETIC_TIMESTAMP0 = 16_000_000_000_000_000  # 17 digits, like FLSea's file stems
FRAME_PERIOD_US = 50_000  # 20 frames per second
MOTION_SAMPLE = 240  # frames read to choose a frame step from measured motion


def synthetic_scene_specs(cfg: SyntheticConfig) -> list[synthetic.SceneSpec]:
    """The scenes the benchmark renders, each seeded from cfg.seed and its index."""
    return [
        synthetic.SceneSpec(
            name=f"canyon_{i}", seed=cfg.seed * 1000 + i, frames=cfg.frames, width=cfg.width, height=cfg.height,
            water=cfg.water[i % len(cfg.water)], speed=cfg.speed, vehicle_light=i in cfg.vehicle_light_scenes)
        for i in range(cfg.scenes)
    ]


def _twin_path(spec: synthetic.SceneSpec) -> Path:
    """Where a scene's in-air twin sits inside the raw folder."""
    return Path("in_air") / spec.name / spec.name


def _stem(k: int) -> str:
    """Frame k's file stem: a 17-digit microsecond timestamp at 20 frames per second, like FLSea's."""
    return f"{SYNTHETIC_TIMESTAMP0 + k * FRAME_PERIOD_US:017d}"


def build_synthetic(cfg: SyntheticConfig, raw_dir: Path, progress: bool = True, workers: int = 1) -> None:
    """Render every scene and its in-air twin into raw_dir (FLSea layout plus masks and poses).

    workers: scenes rendered side by side in separate processes. Each scene follows from its own
    seed alone, so the frames are byte for byte those of a one-process render."""
    specs = synthetic_scene_specs(cfg)
    _render_all(_render_scene_files, specs, raw_dir, progress, workers)
    index = {spec.name: {"path": str(Path("canyons") / spec.name / spec.name),
                         "twin": str(_twin_path(spec)), "depth": True, "water": spec.water,
                         "intrinsics": _synthetic_intrinsics(spec).to_dict()} for spec in specs}
    layout.write_dataset_index(raw_dir, "synthetic", index)


def add_embedded_twin(cfg: SyntheticConfig, raw_dir: Path, progress: bool = True, workers: int = 1) -> None:
    """Render the benchmark's in-air twin scenes (their in-air frames alone) beside the data already
    in raw_dir, and add them to its index as air-only scenes: the starts' in-air phase for
    data that has no twin of its own."""
    specs = synthetic_scene_specs(cfg)
    _render_all(_render_air_files, specs, raw_dir, progress, workers)
    index = yaml.safe_load((raw_dir / layout.DATASET_FILE).read_text())  # as the source's builder just wrote it
    for spec in specs:
        if f"in_air_{spec.name}" in index["scenes"]:
            raise UwdepthError(f"data: a scene is already named in_air_{spec.name}, the name of the benchmark's "
                               "in-air twin scene (data.embedded_twin); rename the footage")
        index["scenes"][f"in_air_{spec.name}"] = {"path": str(_twin_path(spec)), "twin": None,
                                                  "depth": False, "role": layout.AIR_SPLIT,
                                                  "intrinsics": _synthetic_intrinsics(spec).to_dict()}
    layout.write_dataset_index(raw_dir, index["source"], index["scenes"])


def _render_all(render, specs: list[synthetic.SceneSpec], raw_dir: Path, progress: bool, workers: int) -> None:
    """render(spec, raw_dir) for every scene, in up to `workers` processes."""
    bar = tqdm(total=len(specs), desc="render", unit="scene", mininterval=2, disable=not progress)
    if workers > 1 and len(specs) > 1:
        context = multiprocessing.get_context("spawn")  # no forked copies of the parent's threads
        with ProcessPoolExecutor(min(workers, len(specs)), mp_context=context) as pool:
            futures = [pool.submit(render, spec, raw_dir) for spec in specs]
            for future in as_completed(futures):
                future.result()
                bar.update()
    else:
        for spec in specs:
            render(spec, raw_dir)
            bar.update()
    bar.close()


def _render_air_files(spec: synthetic.SceneSpec, raw_dir: Path) -> None:
    """One scene's in-air frames alone, named as in the benchmark's twin."""
    air = raw_dir / _twin_path(spec)
    (air / layout.IMAGE_DIR).mkdir(parents=True)
    for k, frame in enumerate(synthetic.render_scene(spec)):
        layout.write_rgb(air / layout.IMAGE_DIR / f"{_stem(k)}.tiff", frame.image_air)


def _render_scene_files(spec: synthetic.SceneSpec, raw_dir: Path) -> None:
    """One scene's frames, depth maps, masks, poses and intrinsics, and its in-air twin's frames."""
    root = raw_dir / "canyons" / spec.name / spec.name
    air = raw_dir / _twin_path(spec)
    for folder in (root / layout.IMAGE_DIR, root / layout.DEPTH_DIR, root / layout.MASK_DIR, air / layout.IMAGE_DIR):
        folder.mkdir(parents=True)
    pose_lines = []
    for k, frame in enumerate(synthetic.render_scene(spec)):
        stem = _stem(k)
        layout.write_rgb(root / layout.IMAGE_DIR / f"{stem}.tiff", frame.image)
        layout.write_depth(root / layout.DEPTH_DIR / f"{stem}{layout.DEPTH_SUFFIX}", frame.depth)
        layout.write_mask(root / layout.MASK_DIR / f"{stem}{layout.MASK_SUFFIX}", frame.background)
        layout.write_rgb(air / layout.IMAGE_DIR / f"{stem}.tiff", frame.image_air)
        pose_lines.append(stem + " " + " ".join(f"{v:.6f}" for v in frame.pose[:3].ravel()))
    (root / "poses.txt").write_text("# stem, then the 3x4 camera-to-world matrix row by row (metres)\n"
                                    + "\n".join(pose_lines) + "\n")
    (root / "intrinsics.yaml").write_text(_yaml(_synthetic_intrinsics(spec).to_dict()))


def _synthetic_intrinsics(spec: synthetic.SceneSpec) -> Intrinsics:
    K = synthetic.intrinsics_for(spec.width, spec.height)
    return Intrinsics(spec.width, spec.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])


def _yaml(data) -> str:
    return yaml.safe_dump(data, sort_keys=False)


def build_flsea(cfg: FlseaConfig, raw_dir: Path, download_dir: Path, train_size: tuple[int, int] = (96, 64),
                target_px: float = 3.0) -> dict:
    """Link an extracted FLSea canyons copy into raw_dir (fetching the archive first if asked).
    With cfg.every "auto" each scene's frame step is chosen from its measured motion at
    train_size (width, height). Returns {scene: motion measurement} for the auto scenes."""
    if cfg.root:
        root = Path(cfg.root).expanduser()
    elif cfg.url:
        from uwdepth.data.download import fetch_archive

        root = fetch_archive(cfg.url, cfg.sha256, download_dir, download_dir / "flsea")
    else:
        raise UwdepthError("params.yaml: data.source is 'flsea' but neither data.flsea.root nor data.flsea.url is set")
    root = _find_canyons_root(root)
    calibration = Path(cfg.calibration) if cfg.calibration else root / "calibration.yaml"
    base = layout.read_intrinsics(calibration) if calibration.exists() else layout.FLSEA_CANYONS_INTRINSICS
    if cfg.calibration and not calibration.exists():
        raise UwdepthError(f"{calibration}: calibration file not found (data.flsea.calibration)")
    index, motion = {}, {}
    for name in cfg.scenes:
        scene_dir = root / "canyons" / name
        if not (scene_dir / name / layout.IMAGE_DIR).is_dir():
            raise UwdepthError(f"{scene_dir / name / layout.IMAGE_DIR}: missing (FLSea layout is "
                               "canyons/<scene>/<scene>/{imgs,depth})")
        link = raw_dir / "canyons" / name
        link.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(scene_dir.resolve(), link, target_is_directory=True)  # FLSea is tens of GB: never copied
        frames = layout.scan_scene(name, link / name, base, require_depth=True).frames
        height, width = layout.read_rgb(frames[0].image).shape[:2]
        intrinsics = _matching_intrinsics(base, width, height, str(frames[0].image))
        step = cfg.every
        if step == "auto":
            sample = [layout.read_rgb(f.image) for f in frames[:MOTION_SAMPLE]]
            motion[name] = auto_step(sample, *train_size, target_px)
            step = motion[name]["chosen"]
        index[name] = {"path": str(Path("canyons") / name / name), "twin": None, "depth": True,
                       "intrinsics": intrinsics.to_dict(), "every": step}
    layout.write_dataset_index(raw_dir, "flsea", index)
    return motion


def _find_canyons_root(root: Path) -> Path:
    """Accept the folder holding canyons/ or any single folder level above it."""
    if (root / "canyons").is_dir():
        return root
    children = [c for c in root.iterdir() if (c / "canyons").is_dir()] if root.is_dir() else []
    if len(children) == 1:
        return children[0]
    raise UwdepthError(f"{root}: no canyons/ folder here (expected FLSea's canyons/<scene>/<scene>/imgs layout)")


def _matching_intrinsics(base: Intrinsics, width: int, height: int, source: str) -> Intrinsics:
    """Scale intrinsics to a frame size; refuse a different aspect ratio (a crop, not a resize)."""
    if abs(base.width / base.height - width / height) > 0.01:
        raise UwdepthError(f"{source}: frames are {width}x{height} but the intrinsics are for "
                           f"{base.width}x{base.height} (a different aspect ratio)")
    return base.scaled(width, height)


def build_folder(cfg: FolderConfig, raw_dir: Path, progress: bool = True, train_size: tuple[int, int] = (96, 64),
                 target_px: float = 3.0) -> dict:
    """Import a user's frames (a folder of images or a video file) as one scene without depth,
    every frame kept: cfg.every is the scene's frame gap, the frames between a target and its
    sources; "auto" chooses it from the motion measured on the first frames at train_size (width,
    height). Returns {scene: motion measurement} when auto."""
    if not cfg.path:
        raise UwdepthError("params.yaml: data.source is 'folder' but data.folder.path is not set")
    if not cfg.intrinsics:
        raise UwdepthError("params.yaml: data.folder.intrinsics must name an intrinsics YAML for your camera")
    source = Path(cfg.path).expanduser().resolve()
    base = layout.read_intrinsics(cfg.intrinsics)
    # The scene is named after the footage, reduced to a safe folder name inside raw_dir.
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", source.stem).strip("_") or "footage"
    rel = Path("footage") / name / name
    images = raw_dir / rel / layout.IMAGE_DIR
    images.mkdir(parents=True)
    gap, motion = cfg.every, {}
    if gap == "auto":
        sample = [rgb for _, rgb in itertools.islice(iter_footage(source, 1, None, progress=False), MOTION_SAMPLE)]
        motion[name] = auto_step(sample, *train_size, target_px)
        gap = motion[name]["chosen"]
    count = 0
    for k, (_, rgb) in enumerate(iter_footage(source, 1, cfg.max_frames, progress)):
        layout.write_rgb(images / f"{k:08d}.tiff", rgb)
        shape = rgb.shape[:2]
        count += 1
    if count < 3:
        raise UwdepthError(f"{source}: {count} usable frames; training needs at least 3")
    intrinsics = _matching_intrinsics(base, shape[1], shape[0], str(cfg.intrinsics))
    layout.write_dataset_index(raw_dir, "folder", {name: {"path": str(rel), "twin": None, "depth": False,
                                                          "intrinsics": intrinsics.to_dict(), "frame_gap": gap}})
    return motion


def natural_key(path: Path) -> list:
    """Sort key that orders frame_2 before frame_10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _inside(path: Path, folder: Path) -> Path:
    """path, refused unless its links resolve to a file inside folder (a footage folder may link
    its frames, but not to files elsewhere) and do not loop."""
    try:
        real, root = path.resolve(strict=True), folder.resolve(strict=True)
    except (OSError, RuntimeError) as err:  # RuntimeError: a link loop, before Python 3.13
        raise UwdepthError(f"{path}: cannot resolve ({getattr(err, 'strerror', None) or 'a symbolic link loop'})") \
            from None
    if root not in real.parents:
        raise UwdepthError(f"{path}: links to {real}, outside the footage folder {root}")
    return path


def iter_footage(source: Path, every: int = 1, max_frames: int | None = None, progress: bool = True):
    """Yield (name, RGB uint8 [H,W,3]) for a video file's frames (name: the frame index) or a
    folder's images in natural order (name: the file stem; two files with one stem are refused)."""
    if source.is_dir():
        paths = sorted((_inside(p, source) for p in source.iterdir() if p.suffix.lower() in layout.IMAGE_EXTENSIONS),
                       key=natural_key)
        stems = [p.stem for p in paths]
        if len(set(stems)) != len(stems):
            twin = next(s for s in stems if stems.count(s) > 1)
            raise UwdepthError(f"{source}: two images share the name {twin!r}; keep one format per frame")
        if not paths:
            raise UwdepthError(f"{source}: no images ({', '.join(layout.IMAGE_EXTENSIONS)}) in this folder")
        chosen = paths[::every][:max_frames]
        _check_frame_count(source, len(chosen), max_frames)
        shape = None
        for path in tqdm(chosen, desc="import", unit="frame", mininterval=2, disable=not progress):
            rgb = layout.read_rgb(path)
            shape = _same_size(path, rgb, shape)
            yield path.stem, rgb
        return
    if not source.is_file():
        raise UwdepthError(f"{source}: no such file or folder")
    capture = cv2.VideoCapture(str(source))
    if not capture.isOpened():
        raise UwdepthError(f"{source}: cannot open video (unknown format or corrupt file)")
    width, height = (int(capture.get(p)) for p in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT))
    if width * height > layout.max_pixels():
        capture.release()
        raise UwdepthError(f"{source}: video frames are {width}x{height} pixels, more than the cap of "
                           f"{layout.max_pixels()} (data.max_pixels)")
    yielded = index = 0
    shape = None
    try:
        while max_frames is None or yielded < max_frames:
            ok, bgr = capture.read()
            if not ok:
                break
            # what the container declares may be 0 or wrong, and a stream may change size midway
            shape = _same_size(Path(f"{source} frame {index}"), bgr, shape)
            if index % every == 0:
                yielded += 1
                _check_frame_count(source, yielded, max_frames)
                yield f"{index:08d}", np.ascontiguousarray(bgr[..., ::-1])
            index += 1
    finally:
        capture.release()
    if index == 0:
        raise UwdepthError(f"{source}: video has no decodable frames")


# Frames imported from footage when data.max_frames is not set: an hour of 15 fps video, some 60 GB
# of frames at 640x480. More is refused rather than filling the disk.
MAX_FOOTAGE_FRAMES = 54_000


def _check_frame_count(source: Path, count: int, max_frames: int | None) -> None:
    if max_frames is None and count > MAX_FOOTAGE_FRAMES:
        raise UwdepthError(f"{source}: more than {MAX_FOOTAGE_FRAMES} frames to import; set data.max_frames "
                           "(or data.folder.every) to take fewer")


def _same_size(where: Path, frame: np.ndarray, shape: tuple | None) -> tuple:
    """The frame's shape, refused when over the pixel cap or unlike the earlier frames'."""
    height, width = frame.shape[:2]
    if width * height > layout.max_pixels():
        raise UwdepthError(f"{where}: frame is {width}x{height} pixels, more than the cap of {layout.max_pixels()} "
                           "(data.max_pixels)")
    if shape is not None and frame.shape != shape:
        raise UwdepthError(f"{where}: frame is {width}x{height}, earlier frames are {shape[1]}x{shape[0]}")
    return frame.shape


def build_raw(source: str, synthetic_cfg: SyntheticConfig, flsea_cfg: FlseaConfig, folder_cfg: FolderConfig,
              raw_dir: Path, *, download_dir: Path, progress: bool = True, train_size: tuple[int, int] = (96, 64),
              target_px: float = 3.0, workers: int = 1, embedded_twin: bool = False) -> dict:
    """Fill the empty folder raw_dir from the chosen source. Returns the motion measured for
    frame steps chosen automatically ({scene: measurement}; empty otherwise). workers: processes
    rendering the embedded benchmark's scenes side by side. embedded_twin: also render the
    benchmark's in-air twin beside FLSea or footage (the benchmark has its own)."""
    if source == "synthetic":
        build_synthetic(synthetic_cfg, raw_dir, progress, workers)
        return {}
    if source == "flsea":
        motion = build_flsea(flsea_cfg, raw_dir, download_dir, train_size, target_px)
    elif source == "folder":
        motion = build_folder(folder_cfg, raw_dir, progress, train_size, target_px)
    else:
        raise ValueError(f"unknown data source {source!r}")  # a new source without its branch here: a bug
    if embedded_twin:
        add_embedded_twin(synthetic_cfg, raw_dir, progress, workers)
    return motion
