"""The on-disk dataset: FLSea's layout, its readers, and the paper's split rule.

Every source (embedded benchmark, FLSea, a user's footage) ends up as::

    data/raw/dataset.yaml                       what is where, intrinsics per scene
    data/raw/<group>/<scene>/<scene>/imgs/<stem>.tiff
    data/raw/<group>/<scene>/<scene>/depth/<stem>_SeaErra_abs_depth.tif   (float32 m, 0 = none)
    data/raw/<group>/<scene>/<scene>/masks/<stem>_background.png          (optional)

so the rest of the pipeline has one reader. Frame ids are scene-qualified:
``<scene>/<stem>``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from uwdepth.data.image_size import FORMATS, image_header
from uwdepth.errors import UwdepthError
from uwdepth.textfiles import load_yaml, read_text

IMAGE_DIR, DEPTH_DIR, MASK_DIR = "imgs", "depth", "masks"
DEPTH_SUFFIX = "_SeaErra_abs_depth.tif"
MASK_SUFFIX = "_background.png"
FLSEA_MASK_SUFFIX = "_skyMask.png"  # FLSea ships its sky masks beside the images
IMAGE_EXTENSIONS = (".tiff", ".tif", ".png", ".jpg", ".jpeg")
SPLITS = ("train", "val", "test")
AIR_SPLIT = "air"  # in-air scenes for the starts only (the embedded twin beside other data)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics at a given image size, plus optional OpenCV distortion coefficients."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = ()

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The same camera for an image resized to width x height (distortion is size-free)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, self.dist)

    def matrix(self) -> np.ndarray:
        """K: [3,3] float64."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def to_dict(self) -> dict:
        return {"width": int(self.width), "height": int(self.height), "fx": float(self.fx),
                "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
                "dist": [float(d) for d in self.dist]}


# Published FLSea canyons intrinsics at 968x608, with their radial-tangential distortion: the
# default calibration of real canyons data, and the field of view the embedded benchmark keeps.
FLSEA_CANYONS_INTRINSICS = Intrinsics(968, 608, 1175.3913, 1174.2805, 466.2595, 271.2117,
                                      (-0.1328, 0.0980, -0.00473, 0.000713))


MAX_FRAME_SIDE = 65536


def _frame_size(value, key: str, source: str) -> int:
    """A width or height: a whole number of pixels (968 or 968.0; not a bool, not 1.5), at most MAX_FRAME_SIDE."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not 0 < value <= MAX_FRAME_SIDE:
        raise UwdepthError(f"{source}: intrinsics {key} must be a whole number of pixels in [1, {MAX_FRAME_SIDE}], "
                           f"got {str(value)[:40]!r}")
    return value


def intrinsics_from_dict(data, source: str) -> Intrinsics:
    """Validate intrinsics given as ``fx, fy, cx, cy`` or a 3x3 ``K``, with ``width``, ``height``."""
    if not isinstance(data, dict):
        raise UwdepthError(f"{source}: intrinsics must be a mapping with width, height and fx/fy/cx/cy or K")
    try:
        width, height = (_frame_size(data[k], k, source) for k in ("width", "height"))
        if "K" in data:
            K = np.asarray(data["K"], dtype=np.float64)
            if K.shape != (3, 3):
                raise UwdepthError(f"{source}: K must be 3x3, got shape {K.shape}")
            fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        else:
            fx, fy, cx, cy = (float(data[k]) for k in ("fx", "fy", "cx", "cy"))
        dist = tuple(float(d) for d in data.get("dist") or ())
    except KeyError as err:
        raise UwdepthError(f"{source}: intrinsics lack {err.args[0]!r}") from None
    except (TypeError, ValueError, OverflowError) as err:  # OverflowError: int(inf)
        raise UwdepthError(f"{source}: intrinsics are not finite numbers ({err})") from None
    values = (width, height, fx, fy, cx, cy)
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise UwdepthError(f"{source}: intrinsics must be positive and finite, got "
                           f"width={width} height={height} fx={fx} fy={fy} cx={cx} cy={cy}")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise UwdepthError(f"{source}: the principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} frame")
    if len(dist) not in (0, 4, 5, 8, 12, 14) or not all(math.isfinite(d) for d in dist):
        raise UwdepthError(f"{source}: dist must hold 4, 5, 8, 12 or 14 finite coefficients, got {len(dist)}")
    return Intrinsics(width, height, float(fx), float(fy), float(cx), float(cy), dist)


def read_intrinsics(path: str | Path) -> Intrinsics:
    """Read an intrinsics YAML file (see :func:`intrinsics_from_dict`)."""
    path = Path(path)
    return intrinsics_from_dict(load_yaml(shown(path), "intrinsics file"), str(path))


# ---------------------------------------------------------------- image readers
def shown(path: str | Path) -> Path:
    """The path to name in an error: the user's own file where ``path`` runs through a link
    (FLSea scenes are linked into data/raw, never copied), else ``path`` as given."""
    path = Path(path)
    try:
        real = path.resolve()
    except OSError:
        return path
    return real if real != path.absolute() else path


def read_rgb(path: str | Path) -> np.ndarray:
    """Read a colour frame as RGB uint8 [H,W,3].

    Grayscale frames are replicated to three channels, 16-bit frames are scaled to
    8 bits and an alpha channel is dropped; anything else is refused.
    """
    path = Path(path)
    image = decode_image(path, cv2.IMREAD_UNCHANGED, "image")
    if image is None or image.size == 0:
        raise UwdepthError(f"{shown(path)}: cannot decode image (corrupt, truncated or not an image)")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise UwdepthError(f"{shown(path)}: expected an 8- or 16-bit image, got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = image[..., :3]
    elif image.ndim != 3 or image.shape[2] not in (1, 3):
        raise UwdepthError(f"{shown(path)}: expected an RGB image, got shape {image.shape}")
    if image.shape[2] == 1:
        image = np.repeat(image, 3, axis=2)
    return np.ascontiguousarray(image[..., ::-1])  # OpenCV stores BGR


def read_depth(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a float32 depth map in metres [H,W]; 0 marks pixels without ground truth.

    shape: the (H, W) it must have (its image's size). NaN, inf and negative values are refused.
    """
    path = Path(path)
    depth = decode_image(path, cv2.IMREAD_UNCHANGED, "depth map", floats=True)
    if depth is None:
        raise UwdepthError(f"{shown(path)}: cannot decode depth map (corrupt, truncated or not a TIFF)")
    if depth.dtype not in (np.float32, np.float64) or depth.ndim != 2:
        raise UwdepthError(f"{shown(path)}: expected a single-channel float32 depth map in metres, "
                           f"got {depth.dtype} with shape {depth.shape}")
    if shape is not None and depth.shape != tuple(shape):
        raise UwdepthError(f"{shown(path)}: depth map is {depth.shape[1]}x{depth.shape[0]}, "
                           f"its image is {shape[1]}x{shape[0]}")
    if not np.isfinite(depth).all():
        raise UwdepthError(f"{shown(path)}: depth map contains NaN or inf")
    if (depth < 0).any():
        raise UwdepthError(f"{shown(path)}: depth map contains negative values")
    return depth.astype(np.float32)


def read_mask(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Read a background mask (non-zero = open water) as bool [H,W], resized to shape if needed."""
    path = Path(path)
    mask = decode_image(path, cv2.IMREAD_GRAYSCALE, "mask")
    if mask is None:
        raise UwdepthError(f"{shown(path)}: cannot decode mask")
    if mask.shape != tuple(shape):
        mask = cv2.resize(mask, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    return mask > 127


# Decoded pixels a reader accepts (width x height): six times a 4K frame. data.max_pixels (and
# predict's --max-pixels) change it for the process. Decoded bytes are capped at BYTES_PER_PIXEL per
# pixel of it: what the largest image any reader wants (8-bit RGBA, or a float32 depth map) decodes to.
DEFAULT_MAX_PIXELS = 50_000_000
BYTES_PER_PIXEL = 4
_max_pixels = DEFAULT_MAX_PIXELS


def max_pixels() -> int:
    return _max_pixels


def set_max_pixels(limit: int) -> None:
    """Raise or lower the pixel cap every image reader of this process applies before decoding."""
    global _max_pixels
    _max_pixels = int(limit)


def decode_image(path: str | Path, flags: int, what: str = "image", floats: bool = False) -> np.ndarray | None:
    """cv2.imread, after checking the file exists, is not empty, is of a format told by its first
    bytes, and declares in its own header at most the pixel cap, at most BYTES_PER_PIXEL bytes per
    pixel of the cap once decoded, and samples the reader takes: 8- or 16-bit integers, or (``floats``)
    one channel of floats. None when OpenCV cannot decode it."""
    path = Path(path)
    require_nonempty(path, what)
    try:
        header = image_header(path)
    except OSError as err:
        raise UwdepthError(f"{shown(path)}: cannot read {what} ({err.strerror})") from None
    if header is None:
        raise UwdepthError(f"{shown(path)}: {what} has no header that declares its size (read: {FORMATS})")
    size = f"{header.width}x{header.height}"
    if header.width * header.height > _max_pixels:
        raise UwdepthError(f"{shown(path)}: {what} declares {size} pixels, more than the cap of "
                           f"{_max_pixels} (data.max_pixels, or --max-pixels for predict)")
    if header.decoded_bytes > BYTES_PER_PIXEL * _max_pixels:
        raise UwdepthError(f"{shown(path)}: {what} declares {size}x{header.channels} samples of {header.bits} bits, "
                           f"{header.decoded_bytes} bytes decoded, more than the cap of "
                           f"{BYTES_PER_PIXEL * _max_pixels} ({BYTES_PER_PIXEL} per pixel of data.max_pixels, or of "
                           "--max-pixels for predict)")
    samples = f"{header.channels} channels of {header.bits}-bit {'floats' if header.floating else 'integers'}"
    if header.floating and (not floats or header.channels != 1):
        raise UwdepthError(f"{shown(path)}: {what} declares {samples}; expected "
                           + ("one channel of floats or " if floats else "") + "8- or 16-bit integers")
    if not header.floating and header.bits > 16 or header.bits not in (1, 2, 4, 8, 12, 16, 32, 64):
        raise UwdepthError(f"{shown(path)}: {what} declares {samples}; expected 8- or 16-bit integers")
    try:
        return cv2.imread(str(path), flags)
    except cv2.error as err:
        raise UwdepthError(f"{shown(path)}: cannot decode {what} ({' '.join(str(err).split())[-120:]})") from None


def read_depth_array(path: str | Path, what: str = "depth array") -> np.ndarray:
    """A 2-D numeric array [H,W] from a .npy file, its shape and type read from the header first so
    that no header can make the load allocate more than the pixel cap."""
    path = Path(path)
    require_nonempty(path, what)
    try:
        with open(path, "rb") as handle:
            read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                           (2, 0): np.lib.format.read_array_header_2_0}.get(np.lib.format.read_magic(handle))
            if read_header is None:  # version 3 exists only for structured types, never a depth map
                raise ValueError("an .npy format version other than 1.0 or 2.0")
            shape, _, dtype = read_header(handle)
            if len(shape) != 2 or dtype.kind not in "uif" or dtype.hasobject:
                raise UwdepthError(f"{shown(path)}: expected a 2-D numeric {what}, got {dtype} with shape {shape}")
            if shape[0] * shape[1] > _max_pixels:
                raise UwdepthError(f"{shown(path)}: {what} declares {shape[1]}x{shape[0]} values, more than the cap "
                                   f"of {_max_pixels} (data.max_pixels, or --max-pixels for predict)")
            handle.seek(0)
            return np.load(handle, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise UwdepthError(f"{shown(path)}: cannot read {what} ({' '.join(str(err).split())[:120]})") from None


def require_nonempty(path: Path, what: str) -> None:
    try:
        size = path.stat().st_size
    except OSError:
        raise UwdepthError(f"{shown(path)}: {what} not found") from None
    if size == 0:
        raise UwdepthError(f"{shown(path)}: {what} is an empty file")


def write_image(path: Path, image: np.ndarray, what: str = "image") -> None:
    """cv2.imwrite, refused in one line where OpenCV writes nothing (a full disk, an unknown extension)."""
    try:
        written = cv2.imwrite(str(path), image)
    except cv2.error as err:  # an extension OpenCV has no writer for
        raise UwdepthError(f"{path}: cannot write {what} ({' '.join(str(err).split())[-120:]})") from None
    if not written:
        raise UwdepthError(f"{path}: cannot write {what}")


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    """Write RGB uint8 [H,W,3] losslessly (TIFF as FLSea)."""
    write_image(path, np.ascontiguousarray(rgb[..., ::-1]))


def write_depth(path: Path, depth: np.ndarray) -> None:
    write_image(path, depth.astype(np.float32), "depth map")


def write_mask(path: Path, mask: np.ndarray) -> None:
    write_image(path, mask.astype(np.uint8) * 255, "mask")


# ---------------------------------------------------------------- scenes
@dataclass(frozen=True)
class Frame:
    """One frame of a scene; depth and mask are None where the data has none."""

    scene: str
    stem: str
    image: Path
    depth: Path | None
    mask: Path | None

    @property
    def id(self) -> str:
        return f"{self.scene}/{self.stem}"


@dataclass
class Scene:
    """A scene: frames in temporal order, its camera, and its in-air twin folder if any. An
    ``air_only`` scene is itself in air (the embedded twin rendered beside other data): it feeds
    the starts' in-air phase and no split that rows train or are scored on."""

    name: str
    root: Path
    intrinsics: Intrinsics
    frames: list[Frame] = field(default_factory=list)
    twin_root: Path | None = None
    air_only: bool = False
    frame_gap: int = 1  # frames between a target and its sources (train.frame_ids are multiplied by it)

    @property
    def has_depth(self) -> bool:
        return bool(self.frames) and all(f.depth is not None for f in self.frames)

    def twin_image(self, frame: Frame) -> Path:
        """The in-air twin of a frame (same stem under the twin's imgs/)."""
        if self.twin_root is None:
            raise UwdepthError(f"scene {self.name}: has no in-air twin")
        return self.twin_root / IMAGE_DIR / frame.image.name


def scan_scene(name: str, root: Path, intrinsics: Intrinsics, require_depth: bool,
               twin_root: Path | None = None, *, every: int = 1, air_only: bool = False, frame_gap: int = 1) -> Scene:
    """List and pair a scene folder's frames (<root>/imgs, depth, masks), sorted by stem; keep
    every ``every``-th (the scene's frame step)."""
    image_dir = root / IMAGE_DIR
    if not image_dir.is_dir():
        raise UwdepthError(f"{shown(image_dir)}: missing image folder of scene {name}")
    images = sorted(p for p in image_dir.iterdir()
                    if p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.endswith(FLSEA_MASK_SUFFIX))
    if not images:
        raise UwdepthError(f"{shown(image_dir)}: scene {name} has no frames")
    depth_dir = root / DEPTH_DIR
    depths = {p.name[: -len(DEPTH_SUFFIX)]: p for p in depth_dir.glob(f"*{DEPTH_SUFFIX}")} if depth_dir.is_dir() else {}
    if require_depth and not depths:
        raise UwdepthError(f"{shown(depth_dir)}: scene {name} has no depth maps (*{DEPTH_SUFFIX})")
    stems = [p.stem for p in images]
    if depths:
        unpaired_img = [s for s in stems if s not in depths]
        unpaired_depth = sorted(set(depths) - set(stems))
        if unpaired_img:
            raise UwdepthError(f"{shown(image_dir / images[stems.index(unpaired_img[0])].name)}: no depth map "
                               f"{unpaired_img[0]}{DEPTH_SUFFIX} ({len(unpaired_img)} images unpaired in scene {name})")
        if unpaired_depth:
            raise UwdepthError(f"{shown(depths[unpaired_depth[0]])}: depth map without an image "
                               f"({len(unpaired_depth)} unpaired in scene {name})")
    frames = []
    for image, stem in list(zip(images, stems))[::every]:
        mask = root / MASK_DIR / f"{stem}{MASK_SUFFIX}"
        if not mask.exists():
            mask = image_dir / f"{stem}{FLSEA_MASK_SUFFIX}"
        frames.append(Frame(name, stem, image, depths.get(stem), mask if mask.exists() else None))
    return Scene(name=name, root=root, intrinsics=intrinsics, frames=frames, twin_root=twin_root, air_only=air_only,
                 frame_gap=frame_gap)


DATASET_FILE = "dataset.yaml"


def write_dataset_index(raw_dir: Path, source: str, scenes: dict[str, dict]) -> None:
    """Describe a raw folder. scenes: name -> {path, intrinsics (dict), twin (path|None), depth (bool),
    and optionally role: air (an in-air scene for the starts alone)}."""
    text = yaml.safe_dump({"source": source, "scenes": scenes}, sort_keys=False)
    (raw_dir / DATASET_FILE).write_text(text)


def load_dataset(raw_dir: str | Path) -> tuple[str, list[Scene]]:
    """Read a raw folder written by the download_split stage. Returns (source, scenes)."""
    raw_dir = Path(raw_dir)
    index = raw_dir / DATASET_FILE
    if not index.exists():
        raise UwdepthError(f"{index}: missing; run the download_split stage first")
    data = load_yaml(index, "dataset index")
    if not isinstance(data, dict) or not isinstance(data.get("scenes"), dict):
        raise UwdepthError(f"{index}: malformed dataset index")
    scenes = []
    for name, entry in data["scenes"].items():
        _check_index_entry(index, name, entry)
        twin = entry.get("twin")
        scenes.append(scan_scene(name, raw_dir / entry["path"],
                                 intrinsics_from_dict(entry["intrinsics"], f"{index} ({name})"),
                                 require_depth=bool(entry.get("depth")),
                                 twin_root=raw_dir / twin if twin else None, every=_scan_step(entry),
                                 air_only=entry.get("role") == AIR_SPLIT, frame_gap=entry.get("frame_gap", 1)))
    return data.get("source", "unknown"), scenes


def _check_index_entry(index: Path, name, entry) -> None:
    """A scene of the dataset index: relative paths inside the raw folder, intrinsics, a frame step."""
    def relative(value) -> bool:
        return isinstance(value, str) and not Path(value).is_absolute() and ".." not in Path(value).parts

    if not isinstance(entry, dict) or not relative(entry.get("path")) or "intrinsics" not in entry:
        raise UwdepthError(f"{index}: scene {str(name)[:40]!r} needs a relative path inside the folder and intrinsics")
    if entry.get("twin") is not None and not relative(entry["twin"]):
        raise UwdepthError(f"{index}: scene {str(name)[:40]!r}: twin must be a relative path inside the folder")
    if entry.get("role") not in (None, AIR_SPLIT):
        raise UwdepthError(f"{index}: scene {str(name)[:40]!r}: role must be {AIR_SPLIT} or absent")
    for key in ("every", "frame_gap"):
        value = entry.get(key, 1)
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10_000:
            raise UwdepthError(f"{index}: scene {str(name)[:40]!r}: {key} must be a whole number in [1, 10000]")


def _scan_step(entry: dict) -> int:
    """The frame step still to apply when scanning a scene: its ``every``, unless the importer
    already kept only every ``every``-th frame (``stepped_on_import``, a user's footage)."""
    return 1 if entry.get("stepped_on_import") else int(entry.get("every", 1))


# ---------------------------------------------------------------- split
# Held-out targets a label-free check needs at the least: fewer and its blocks are a frame or two.
MIN_HELD_OUT_TARGETS = 10


def _held_out(frames: int, share: float, reach: int) -> int:
    """How many of a scene's last frames to hold out: the share, but at least enough for
    MIN_HELD_OUT_TARGETS targets whose sources (reach frames either side) lie inside the block,
    and never more than half the scene."""
    return min(frames // 2, max(math.ceil(share * frames), MIN_HELD_OUT_TARGETS + 2 * reach))


def split_scenes(scenes: list[Scene], test_frames: int, val_frames: int, train_only: list[str],
                 min_train: int = 3, *, holdout: float = 0.0, max_offset: int = 1) -> dict[str, list[str]]:
    """The paper's split, per scene: test = the last ``test_frames`` frames, val = the
    ``val_frames`` before them, train = the rest. Scenes in ``train_only`` go wholly to train;
    scenes without depth (footage) too, but for their last ``holdout`` share, which goes to val:
    frames never trained on, where a run is scored without labels (at least MIN_HELD_OUT_TARGETS
    targets with their sources, max_offset times the scene's frame gap away, inside the block).
    Air-only scenes go wholly to ``air`` (a key present only then). Returns split -> frame ids in
    temporal order."""
    split = {name: [] for name in SPLITS}
    for scene in scenes:
        ids = [f.id for f in scene.frames]
        if scene.air_only:
            split.setdefault(AIR_SPLIT, []).extend(ids)
            continue
        if scene.name in train_only:
            split["train"] += ids
            continue
        if not scene.has_depth:
            held = _held_out(len(ids), holdout, scene.frame_gap * max_offset) if holdout > 0 else 0
            split["train"] += ids[:len(ids) - held]
            split["val"] += ids[len(ids) - held:]
            continue
        needed = test_frames + val_frames + min_train
        if len(ids) < needed:
            raise UwdepthError(f"scene {scene.name}: has {len(ids)} frames, the split needs at least {needed} "
                               f"(eval.test_frames={test_frames} + data.val_frames={val_frames} + {min_train} to train)")
        n_train = len(ids) - test_frames - val_frames
        split["train"] += ids[:n_train]
        split["val"] += ids[n_train:n_train + val_frames]
        split["test"] += ids[n_train + val_frames:]
    if not split["train"]:
        raise UwdepthError("the split has no training frames")
    return split


def write_splits(split_dir: Path, split: dict[str, list[str]]) -> None:
    for name in [*SPLITS, *([AIR_SPLIT] if AIR_SPLIT in split else [])]:
        (split_dir / f"{name}.txt").write_text("".join(f"{i}\n" for i in split[name]))


def read_splits(split_dir: str | Path) -> dict[str, list[str]]:
    """Every split list written by write_splits (air only where there is one)."""
    names = [*SPLITS, *([AIR_SPLIT] if (Path(split_dir) / f"{AIR_SPLIT}.txt").exists() else [])]
    return {name: read_split(split_dir, name) for name in names}


def read_split(split_dir: str | Path, name: str) -> list[str]:
    path = Path(split_dir) / f"{name}.txt"
    try:
        return [line.strip() for line in path.read_text().splitlines() if line.strip()]
    except OSError:
        raise UwdepthError(f"{path}: missing split list; run the download_split stage first") from None


def training_targets(frame_ids: list[str], offsets: list[int], gaps: dict[str, int] | None = None
                     ) -> list[tuple[int, ...]]:
    """Indices (target, source...) into ``frame_ids`` for every frame whose temporal
    neighbours at all ``offsets`` (times its scene's frame gap) exist in the same scene and list.

    frame_ids: one split's ids in temporal order. offsets: e.g. [-1, 1]. gaps: scene -> frame gap
    (default 1), e.g. {"dive": 7} makes a dive's sources the frames 7 before and after.
    """
    scene_of = [fid.split("/", 1)[0] for fid in frame_ids]
    gaps = gaps or {}
    out = []
    for i, scene in enumerate(scene_of):
        js = [i + o * gaps.get(scene, 1) for o in offsets]
        if all(0 <= j < len(frame_ids) and scene_of[j] == scene for j in js):
            out.append((i, *js))
    return out


def read_poses(path: Path) -> dict[str, np.ndarray]:
    """Read a poses.txt: key -> camera-to-world [4,4].

    Two line formats: ``<stem> r11 r12 r13 tx ... r33 tz`` (the 3x4 matrix row by row, as the
    benchmark writes it) and TUM's ``timestamp tx ty tz qx qy qz qw`` (what SLAM and VIO tools
    write; the key is the timestamp as written). Lines starting with # are comments. A file
    in neither format raises UwdepthError naming the line.
    """
    poses = {}
    for number, line in enumerate(read_text(shown(path), "poses file").splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        key, *fields = line.split()
        try:
            values = np.asarray(fields, dtype=np.float64)
        except ValueError:
            values = np.empty(0)
        if values.size not in (12, 7) or not np.isfinite(values).all():
            raise UwdepthError(f"{shown(path)}: line {number}: neither '<stem> + 12 values' (3x4 matrix) nor TUM "
                               "'timestamp tx ty tz qx qy qz qw'")
        pose = np.eye(4)
        if values.size == 12:
            pose[:3] = values.reshape(3, 4)
        else:
            pose[:3, :3] = quaternion_to_rotation(values[3:])
            pose[:3, 3] = values[:3]
        poses[key] = pose
    return poses


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix [3,3] of a quaternion (qx, qy, qz, qw), normalised first (TUM's order)."""
    norm = np.linalg.norm(q)
    if norm == 0:
        raise UwdepthError("a pose quaternion is zero")
    x, y, z, w = np.asarray(q, dtype=np.float64) / norm
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
