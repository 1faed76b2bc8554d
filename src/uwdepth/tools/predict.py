"""Depth for a user's own dives: predictors, metric scale, and the files predict writes."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from uwdepth.data import layout
from uwdepth.errors import UwdepthError
from uwdepth.evaluation import priors
from uwdepth.models import checkpoint as ckpt
from uwdepth.models import disp_to_depth
from uwdepth.textfiles import read_text

MAX_PNG_MM = 65535


@dataclass
class Prediction:
    """One frame's output at the input's size. depth: [H,W] (network units until scaled);
    disp: [H,W] scaled disparity (None for priors)."""

    depth: np.ndarray
    disp: np.ndarray | None


class TorchPredictor:
    """A trained depth network (a uwdepth model folder) on RGB uint8 frames of any size."""

    def __init__(self, folder: Path, device: str = "cpu") -> None:
        self.net, self.info = ckpt.load_depth_model(Path(folder))
        self.device = device
        self.net.to(device)

    def disparity(self, batch: np.ndarray) -> np.ndarray:
        """batch: [B,h,w,3] uint8 at the model's size. Returns raw sigmoid disparity [B,h,w]."""
        x = torch.from_numpy(np.ascontiguousarray(batch)).permute(0, 3, 1, 2).float().div(255).to(self.device)
        with torch.no_grad():
            return self.net(x)[("disp", 0)][:, 0].float().cpu().numpy()

    def __call__(self, rgb: np.ndarray) -> Prediction:
        h, w = self.info["height"], self.info["width"]
        small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        scaled, _ = disp_to_depth(self.disparity(small[None])[0], self.info["min_depth"], self.info["max_depth"])
        disp = cv2.resize(scaled.astype(np.float32), (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)
        return Prediction(depth=1.0 / disp, disp=disp)


class OnnxPredictor(TorchPredictor):
    """The exported ONNX depth network run by ONNX Runtime (same pre- and post-processing)."""

    def __init__(self, folder: Path, onnx_path: Path, device: str = "cpu") -> None:
        import onnxruntime as ort

        self.info = ckpt.read_model_info(folder)
        if not Path(onnx_path).exists():
            raise UwdepthError(f"{onnx_path}: no exported model; run `uwdepth export` first")
        providers = ["CPUExecutionProvider"]
        if device == "cuda" and "CUDAExecutionProvider" in ort.get_available_providers():
            providers.insert(0, "CUDAExecutionProvider")
        self.session = ort.InferenceSession(str(onnx_path), providers=providers)
        self.input_name = self.session.get_inputs()[0].name
        shape = self.session.get_inputs()[0].shape
        self.info = {**self.info, "height": shape[2], "width": shape[3]}

    def disparity(self, batch: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(batch.transpose(0, 3, 1, 2), dtype=np.float32) / 255.0
        return np.concatenate([self.session.run(None, {self.input_name: x[i:i + 1]})[0][:, 0] for i in range(len(x))])


class PriorPredictor:
    """A non-learned baseline (ulap, mip, udcp) behind the same interface."""

    def __init__(self, name: str) -> None:
        if name not in priors.PRIORS:
            raise UwdepthError(f"unknown prior {name!r} (have: {', '.join(priors.PRIORS)})")
        self.fn = priors.PRIORS[name]

    def __call__(self, rgb: np.ndarray) -> Prediction:
        return Prediction(depth=self.fn(rgb.astype(np.float32) / 255.0), disp=None)


def model_folder(name_or_path: str, models_dir: Path = Path("data/models"), seed: int | None = None) -> Path:
    """A model folder, or one seed of a row trained by the pipeline (data/models/<name>/s<seed>;
    seed None: the lowest trained)."""
    path = Path(name_or_path)
    if (path / ckpt.MODEL_INFO).exists() or (path / "encoder.pth").exists():  # ours, or a published Monodepth2 folder
        return path
    row = models_dir / name_or_path
    runs = sorted(row.glob("s*"), key=lambda p: int(p.name[1:]) if p.name[1:].isdigit() else -1) if row.is_dir() else []
    if not runs:
        raise UwdepthError(f"{name_or_path}: neither a model folder nor a trained ablation in {models_dir} "
                           "(run `dvc repro` first)")
    if seed is None:
        return runs[0]
    if not (row / f"s{seed}").is_dir():
        raise UwdepthError(f"{name_or_path}: no seed {seed} (trained: {', '.join(p.name[1:] for p in runs)})")
    return row / f"s{seed}"


def resolve_model(name_or_path: str, models_dir: Path = Path("data/models"), seed: int | None = None,
                  device: str = "cpu"):
    """--model: a prior name (ulap, mip, udcp), a row of the pipeline (one seed), or a model folder."""
    if name_or_path in priors.PRIORS:
        return PriorPredictor(name_or_path)
    return TorchPredictor(model_folder(name_or_path, models_dir, seed), device)


# ---------------------------------------------------------------- scale
def scale_from_ground_truth(depth: np.ndarray, gt: np.ndarray) -> float:
    """Median ratio gt / pred over valid ground truth (the evaluation's median scaling)."""
    valid = gt > 0
    if not valid.any():
        raise UwdepthError("ground truth has no valid pixels for median scaling")
    return float(np.median(gt[valid]) / np.median(depth[valid]))


def read_range_csv(path: Path) -> dict[str, tuple[float, int | None, int | None, int]]:
    """Per-frame reference ranges: columns frame, range_m and optional u, v, radius (pixels).

    Returns frame -> (range_m, u, v, radius); u, v None means the image centre."""
    text = read_text(path, "range file").removeprefix("\ufeff")  # a spreadsheet's byte-order mark
    try:
        rows = list(csv.DictReader(io.StringIO(text, newline="")))
    except csv.Error as err:
        raise UwdepthError(f"{path}: not a readable CSV ({err})") from None
    if not rows or not {"frame", "range_m"} <= set(rows[0]):
        raise UwdepthError(f"{path}: expected a CSV with columns frame, range_m (and optional u, v, radius)")
    out = {}
    for k, row in enumerate(rows, start=2):
        try:
            rng = float(row["range_m"])
            u = int(row["u"]) if row.get("u") not in (None, "") else None
            v = int(row["v"]) if row.get("v") not in (None, "") else None
            radius = int(row["radius"]) if row.get("radius") not in (None, "") else 2
        except (TypeError, ValueError):  # TypeError: a short row leaves a column None
            raise UwdepthError(f"{path}: line {k}: range_m, u, v and radius must be numbers") from None
        if not np.isfinite(rng) or rng <= 0:
            raise UwdepthError(f"{path}: line {k}: range_m must be positive, got {row['range_m']}")
        if radius <= 0:
            raise UwdepthError(f"{path}: line {k}: radius must be a positive number of pixels, got {row['radius']}")
        if not row.get("frame"):
            raise UwdepthError(f"{path}: line {k}: no frame name")
        frame = Path(row["frame"]).stem
        if frame in out:
            raise UwdepthError(f"{path}: line {k}: frame {frame} is logged twice")
        out[frame] = (rng, u, v, radius)
    return out


def range_for_frame(ranges: dict, name: str):
    """The CSV row for a frame: by its name, or by frame number, so that 0, 1, 2 match video
    frames named 00000000, 00000001, ... Returns (range_m, u, v, radius) or None."""
    if name in ranges:
        return ranges[name]
    if name.isdigit():
        numbered = {int(k): v for k, v in ranges.items() if k.isdigit()}
        return numbered.get(int(name))
    return None


@dataclass
class Scaled:
    """A frame whose metric scale is known: its payload (what the caller passed along), the scale
    and how it was found ("measured", "interpolated" or "nearest") with a line saying from what."""

    name: str
    payload: object
    scale: float
    how: str
    source: str


class RangeScales:
    """Metric scale from a sparse range log (an altimeter or DVL beside the video, say every 5th
    frame): logged frames are measured (:func:`scale_from_range`), frames between two logged ones
    get a scale interpolated linearly in frame position, and frames before the first or after the
    last take the nearest. At most ``max_gap`` frames are bridged: a frame farther than that from
    every logged frame (between two logs, or before the first or after the last) is one clear error.
    Positions count the frames predict keeps (after --every).

    Frames go in with :meth:`push` in order and come out, scaled, from push and :meth:`finish`;
    at most max_gap frames wait at a time."""

    def __init__(self, ranges: dict, max_gap: int, log_name: str) -> None:
        self.ranges, self.max_gap, self.log_name = ranges, max_gap, log_name
        self.numbered = {int(k): v for k, v in ranges.items() if k.isdigit()}  # video frames 00000005 match 5
        self.pending: list[tuple[int, str, object]] = []
        self.last: tuple[int, str, float] | None = None  # position, name and scale of the last logged frame

    def push(self, position: int, name: str, depth: np.ndarray, payload) -> list[Scaled]:
        row = self.ranges.get(name) or (self.numbered.get(int(name)) if name.isdigit() else None)
        if row is None:
            if self.last is not None and position - self.last[0] > self.max_gap:
                raise UwdepthError(f"{self.log_name}: frame {name} is {position - self.last[0]} frames after the "
                                   f"last logged range ({self.last[1]}), more than --max-gap {self.max_gap}")
            if self.last is None and len(self.pending) >= self.max_gap:
                raise UwdepthError(f"{self.log_name}: no logged range within the first {self.max_gap} frames "
                                   f"(--max-gap); the first frame is {self.pending[0][1]}")
            self.pending.append((position, name, payload))
            return []
        rng, u, v, radius = row
        scale = scale_from_range(depth, rng, u, v, radius)
        where = "centre pixel" if u is None and v is None else f"pixel ({u}, {v})"
        done = [self._fill(p, n, item, position, name, next_scale=scale) for p, n, item in self.pending]
        self.pending = []
        self.last = (position, name, scale)
        return done + [Scaled(name, payload, scale, "measured", f"range {rng} m at the {where}")]

    def _fill(self, position: int, name: str, payload, next_position: int, next_name: str, *,
              next_scale: float) -> Scaled:
        if self.last is None:  # before the first logged frame
            return Scaled(name, payload, next_scale, "nearest", f"the range of frame {next_name}")
        last_position, last_name, last_scale = self.last
        t = (position - last_position) / (next_position - last_position)
        return Scaled(name, payload, last_scale + t * (next_scale - last_scale), "interpolated",
                      f"between the ranges of frames {last_name} and {next_name}")

    def finish(self) -> list[Scaled]:
        """The frames after the last logged one, at its scale."""
        if self.last is None:
            raise UwdepthError(f"{self.log_name}: no frame of the input has a logged range")
        _, last_name, last_scale = self.last
        done = [Scaled(n, item, last_scale, "nearest", f"the range of frame {last_name}") for _, n, item in self.pending]
        self.pending = []
        return done


def scale_from_range(depth: np.ndarray, range_m: float, u: int | None, v: int | None, radius: int = 2) -> float:
    """Scale that makes the median predicted depth in a (2r+1)^2 window at (u, v) equal range_m."""
    h, w = depth.shape
    u = w // 2 if u is None else u
    v = h // 2 if v is None else v
    if not (0 <= u < w and 0 <= v < h):
        raise UwdepthError(f"range pixel ({u}, {v}) is outside the {w}x{h} frame")
    window = depth[max(0, v - radius):v + radius + 1, max(0, u - radius):u + radius + 1]
    return float(range_m / np.median(window))


# ---------------------------------------------------------------- outputs
def depth_png_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres to 16-bit millimetres (0 = invalid, saturates at 65.535 m). Returns uint16."""
    mm = np.where(np.isfinite(depth_m) & (depth_m > 0), np.round(depth_m * 1000.0), 0)
    return np.clip(mm, 0, MAX_PNG_MM).astype(np.uint16)


def backproject_points(depth: np.ndarray, K: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Camera-frame points [N,3] of the kept pixels. depth: [H,W] metres; K: [3,3]; keep: [H,W] bool."""
    v, u = np.nonzero(keep)
    z = depth[v, u]
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def write_ply(path: Path, points: np.ndarray, colours: np.ndarray) -> None:
    """Binary little-endian PLY with float xyz and uchar rgb. points: [N,3]; colours: [N,3] uint8."""
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    record = np.zeros(len(points), dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3)])
    record["xyz"] = points
    record["rgb"] = colours
    path.write_bytes(header.encode() + record.tobytes())


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read back a PLY written by :func:`write_ply`. Returns (points [N,3], colours [N,3])."""
    blob = path.read_bytes()
    end = blob.index(b"end_header\n") + len(b"end_header\n")
    count = int(next(line for line in blob[:end].decode().splitlines() if line.startswith("element vertex")).split()[2])
    record = np.frombuffer(blob[end:], dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3)], count=count)
    return record["xyz"].copy(), record["rgb"].copy()


def intrinsics_for_input(info: dict, intrinsics_file: Path | None, width: int, height: int) -> layout.Intrinsics | None:
    """Intrinsics of the input frames: the YAML when given, else the model's training camera rescaled."""
    if intrinsics_file is not None:
        base = layout.read_intrinsics(intrinsics_file)
    elif info.get("intrinsics"):
        base = layout.intrinsics_from_dict(info["intrinsics"], "model.json")
    else:
        return None
    return base.scaled(width, height)
