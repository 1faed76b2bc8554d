"""Evaluation on the test split: depth metrics, BGerror, per-scene tables, prior baselines."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch

from uwdepth import comparisons
from uwdepth.data import layout
from uwdepth.evaluation import priors
from uwdepth.evaluation.metrics import (
    METRIC_KEYS,
    background_error,
    background_ratio,
    depth_metrics,
    evaluation_background,
    mean_metrics,
)
from uwdepth.models import disp_to_depth
from uwdepth.stats import pearson


@dataclass
class TestFrame:
    """Ground truth of one test frame at its native size. background: BGerror pixels or None."""

    id: str
    scene: str
    gt: np.ndarray
    background: np.ndarray | None


SMOOTH_STD = 4.0  # grey levels: local spread of open water after a light blur (rock texture is far above)


def segment_background(rgb: np.ndarray, gt: np.ndarray, window: int = 7) -> np.ndarray:
    """Open water without a mask file: pixels with no ground-truth depth that are smooth (local
    std of the lightly blurred grey image under SMOOTH_STD in window x window) and connected to
    the top border. It relies on texture, not colour, so blue, green and hazy water alike are
    found (red is absorbed, so open water's dark channel can be low or high).
    rgb: [H,W,3] uint8; gt: [H,W] depth, 0 = none. Returns bool [H,W]."""
    grey = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (3, 3), 0)
    mean = cv2.blur(grey, (window, window))
    spread = np.sqrt(np.clip(cv2.blur(grey * grey, (window, window)) - mean * mean, 0, None))
    candidate = (gt <= 0) & (spread < SMOOTH_STD)
    count, labels = cv2.connectedComponents(candidate.astype(np.uint8))
    top = set(np.unique(labels[0][candidate[0]]))
    return np.isin(labels, list(top)) if top else np.zeros_like(candidate)


def load_test_frames(scenes: list[layout.Scene], ids: list[str], bg_scenes: list[str]) -> list[TestFrame]:
    """Read ground truth and background masks of the listed frames (bg_scenes empty = all)."""
    frames = {f.id: f for s in scenes for f in s.frames}
    out = []
    for fid in ids:
        frame = frames[fid]
        image = layout.read_rgb(frame.image)
        gt = layout.read_depth(frame.depth, image.shape[:2])
        background = None
        if not bg_scenes or frame.scene in bg_scenes:
            mask = layout.read_mask(frame.mask, gt.shape) if frame.mask is not None else segment_background(image, gt)
            background = evaluation_background(mask, gt)
        out.append(TestFrame(fid, frame.scene, gt, background))
    return out


@torch.no_grad()
def predict_disparity(depth_net: torch.nn.Module, frames: np.ndarray, min_depth: float, max_depth: float,
                      batch_size: int = 16, *, device: str = "cpu") -> np.ndarray:
    """Scaled disparity (disp_to_depth's, in [1/max, 1/min]) of uint8 frames [N,h,w,3]. Returns [N,h,w]."""
    depth_net.eval().to(device)
    out = []
    for start in range(0, len(frames), batch_size):
        x = torch.from_numpy(np.array(frames[start:start + batch_size])).permute(0, 3, 1, 2)  # a writable copy
        disp = depth_net(x.float().div(255).to(device))[("disp", 0)]
        out.append(disp_to_depth(disp.float(), min_depth, max_depth)[0][:, 0].cpu().numpy())
    return np.concatenate(out)


def resize_to(x: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a [h,w] map to shape (H, W); returned as is when already that size."""
    return x if x.shape == shape else cv2.resize(x.astype(np.float32), (shape[1], shape[0]),
                                                 interpolation=cv2.INTER_LINEAR)


FRAME_KEYS = (*METRIC_KEYS, "pearson", "scene_r", "bg_error", "bg_ratio")


def beyond_layout_correlation(depth: np.ndarray, gt: np.ndarray, layout_map: np.ndarray, valid: np.ndarray) -> float:
    """scene_r: what a prediction knows of the scene beyond its mean layout. Per frame, log depth and
    log ground truth are each fitted by a line in log layout (the average-scene map, the training
    split's mean depth), and scene_r is the Pearson correlation of what the two fits leave over.
    1 for the ground truth; 0 for the layout, a constant, or any power of the layout (a squeezed or
    stretched layout knows nothing more); scale-free, so median scaling does not change it. (The
    plain correlation of log(pred / layout) with log(gt / layout) would credit a constant with
    whatever the layout's range differs from the ground truth's.)
    depth, gt, layout_map: [H,W] > 0 where valid; valid: bool [H,W]."""
    keep = valid & (depth > 0) & (layout_map > 0)
    if keep.sum() < 3:
        return float("nan")
    log_layout = np.log(layout_map[keep].astype(np.float64))
    design = np.stack([np.ones_like(log_layout), log_layout], axis=1)

    def beyond(values: np.ndarray) -> np.ndarray:
        target = np.log(values[keep].astype(np.float64))
        coef, *_ = np.linalg.lstsq(design, target, rcond=None)
        return target - design @ coef

    residual = beyond(depth)
    if residual.std() <= 1e-6:
        return 0.0  # the layout up to scale and power: nothing beyond it
    r = pearson(residual, beyond(gt))
    return r if np.isfinite(r) else 0.0


def evaluate_depths(test: list[TestFrame], depths: list[np.ndarray] | None, disps: list[np.ndarray] | None,
                    min_depth: float, max_depth: float, *, layout_map: np.ndarray | None = None) -> dict:
    """Metrics of predicted depths (any resolution; resized to the ground truth's).

    depths: predicted depths, or None to use 1 / disparity resized to the ground truth's size
    (Monodepth2 resizes the disparity, then inverts). disps: scaled disparities for the
    background measures and for that, or None for predictors without one (priors). layout_map: the
    average-scene map [h,w] for scene_r (None: scene_r is NaN).
    Returns {"overall": {...}, "per_scene": {scene: {...}}, "frames": n, "per_frame": [rows]},
    each row holding the frame id, its scene and FRAME_KEYS (NaN where a frame has no background).
    """
    rows = []
    for k, frame in enumerate(test):
        depth = resize_to(depths[k], frame.gt.shape) if depths is not None else 1.0 / resize_to(disps[k], frame.gt.shape)
        row = {"id": frame.id, "scene": frame.scene, **depth_metrics(frame.gt, depth, min_depth, max_depth)}
        valid = (frame.gt > min_depth) & (frame.gt < max_depth)
        row["pearson"] = pearson(depth[valid], frame.gt[valid]) if valid.sum() > 1 else float("nan")
        row["scene_r"] = (float("nan") if layout_map is None else
                          beyond_layout_correlation(depth, frame.gt, resize_to(layout_map, frame.gt.shape), valid))
        row["bg_error"] = row["bg_ratio"] = float("nan")
        if disps is not None and frame.background is not None:
            disp = resize_to(disps[k], frame.gt.shape)
            row["bg_error"] = background_error(disp, frame.background)
            row["bg_ratio"] = background_ratio(disp, frame.background, valid)
        rows.append(row)
    numeric = [{k: r[k] for k in FRAME_KEYS} for r in rows]
    scenes = [r["scene"] for r in rows]
    per_scene = {s: mean_metrics([r for r, rs in zip(numeric, scenes) if rs == s]) for s in dict.fromkeys(scenes)}
    return {"overall": mean_metrics(numeric), "per_scene": per_scene, "frames": len(rows), "per_frame": rows,
            "background_frames": int(sum(np.isfinite(r["bg_error"]) for r in rows))}


def evaluate_priors(test: list[TestFrame], frames: np.ndarray, train_depth_mean: np.ndarray | None,
                    min_depth: float, max_depth: float) -> dict[str, dict]:
    """Non-learned rows: ULAP, MIP, UDCP, a constant depth and (when given) the mean
    training depth map ("average scene"). frames: the test frames, uint8 [N,h,w,3]."""
    rgb = [f.astype(np.float32) / 255.0 for f in frames]
    results = {name: evaluate_depths(test, [fn(x) for x in rgb], None, min_depth, max_depth,
                                     layout_map=train_depth_mean)
               for name, fn in priors.PRIORS.items()}
    results["constant"] = evaluate_depths(test, [np.ones(f.shape[:2], np.float32) for f in frames], None,
                                          min_depth, max_depth, layout_map=train_depth_mean)
    if train_depth_mean is not None:
        results["average_scene"] = evaluate_depths(test, [train_depth_mean] * len(test), None, min_depth, max_depth,
                                                   layout_map=train_depth_mean)
    return results


def evaluate_zero_shot(test: list[TestFrame], frames: np.ndarray, folders: dict[str, str | None], min_depth: float,
                       max_depth: float, *, layout_map: np.ndarray | None = None) -> dict[str, dict]:
    """The zero-shot comparison rows (uwdepth.comparisons.zero_shot) whose weights folder is given in
    folders (eval.zero_shot), scored as every row: each predictor's disparity [N,H,W] for the test
    frames (uint8 [N,h,w,3]), median-scaled per frame. Returns {name: evaluate_depths result}."""
    results = {}
    for comparison in comparisons.zero_shot():
        folder = folders.get(comparison.name)
        if folder:
            disps = comparisons.predictor(comparison)(frames, Path(folder))
            results[comparison.name] = evaluate_depths(test, None, list(disps), min_depth, max_depth,
                                                       layout_map=layout_map)
    return results


def mean_training_depth(scenes: list[layout.Scene], ids: list[str], shape: tuple[int, int], limit: int = 200) -> np.ndarray | None:
    """Per-pixel mean ground-truth depth of (up to `limit` evenly spaced) training frames,
    over frames where the pixel has depth. Returns [H,W] or None without depth.
    A map of another size is resized with its holes (depth 0) given no weight: the resized depth
    over the resized share of pixels with depth, so a hole's edge is not averaged in as a near point."""
    frames = {f.id: f for s in scenes for f in s.frames}
    picked = [frames[i] for i in ids if frames[i].depth is not None]
    if not picked:
        return None
    total = np.zeros(shape, np.float64)
    count = np.zeros(shape, np.float64)
    for frame in picked[:: max(1, len(picked) // limit)]:
        depth = layout.read_depth(frame.depth)
        total += resize_to(depth, shape)  # holes are 0, so this is the valid pixels' weighted sum
        count += resize_to((depth > 0).astype(np.float32), shape)
    mean = np.divide(total, count, out=np.zeros(shape, np.float64), where=count > 0)
    fill = mean[mean > 0].mean() if (mean > 0).any() else 1.0
    return np.where(mean > 0, mean, fill).astype(np.float32)


def map_abs_rel(depth_map: np.ndarray, depth: np.ndarray) -> float:
    """AbsRel of one map for every frame, as the val pass scores a network: per frame, median-scaled,
    then the mean over frames that have ground truth. depth_map: [H,W]; depth: [N,H,W] metres, 0 = none."""
    scores = [depth_metrics(np.asarray(gt), depth_map)["abs_rel"] for gt in depth]
    finite = [s for s in scores if np.isfinite(s)]
    return float(np.mean(finite)) if finite else float("nan")


def average_scene_val_abs_rel(raw: Path, splits: Path, val_depth: np.ndarray) -> float:
    """The average-scene map's AbsRel on the val split, claim (0)'s yardstick where choices are made:
    the map of the training frames in raw/ and splits/, scored by :func:`map_abs_rel`.
    val_depth: [N,H,W] metres, 0 = none."""
    _, scenes = layout.load_dataset(raw)
    return map_abs_rel(mean_training_depth(scenes, layout.read_split(splits, "train"), val_depth.shape[1:]), val_depth)


def summarize_seeds(per_seed: dict[str, dict]) -> dict:
    """Mean and sample std (ddof 1) over seeds of the overall metrics. per_seed: s<seed> ->
    evaluate_depths result. A metric no seed could compute (no background anywhere) is NaN in both;
    the std of a single seed is NaN."""
    values = {k: np.array([r["overall"][k] for r in per_seed.values()], dtype=np.float64) for k in FRAME_KEYS}

    def sample_std(v: np.ndarray) -> float:
        finite = v[np.isfinite(v)]
        return float(finite.std(ddof=1)) if len(finite) > 1 else float("nan")

    return {"mean": {k: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for k, v in values.items()},
            "std": {k: sample_std(v) for k, v in values.items()}}


def without_frames(result: dict) -> dict:
    """An evaluate_depths result without its per-frame rows (for the small JSON reports)."""
    return {k: v for k, v in result.items() if k != "per_frame"}


def write_per_frame(path, results: dict[str, dict]) -> None:
    """One CSV of every frame's metrics for several results (seeds or priors), keyed by a 'run' column."""
    frames = [pd.DataFrame(r["per_frame"]).assign(run=run) for run, r in results.items()]
    pd.concat(frames, ignore_index=True).to_csv(path, index=False, float_format="%.6g")


def read_per_frame(path) -> pd.DataFrame:
    """The per-frame CSV of :func:`write_per_frame`."""
    return pd.read_csv(path)


def describe_background(result: dict) -> str:
    """In words, how many test frames the background measures cover."""
    n, total = result["background_frames"], result["frames"]
    if n == 0:
        return (f"no background: none of the {total} test frames has open-water pixels (no mask files, and the "
                "fallback segmentation found none), so BGerror and bg_ratio are not defined")
    return f"background in {n} of {total} test frames"


def background_line(mean: dict, description: str) -> str:
    """The background part of a one-line summary: the two measures, or why there are none."""
    if not np.isfinite(mean.get("bg_error", float("nan"))):
        return description
    return f"BGerror {mean['bg_error']:.3f}, bg_ratio {mean['bg_ratio']:.3f} ({description})"


def seeds_report(name: str, per_seed: dict[str, dict], **extra) -> dict:
    """reports/eval/<name>.json: mean and std over seeds, the background in words, each seed's
    overall and per-scene metrics (per-frame rows go to the per-frame CSV instead)."""
    return {"ablation": name, **summarize_seeds(per_seed), "background": describe_background(next(iter(per_seed.values()))),
            "seeds": {k: without_frames(v) for k, v in per_seed.items()}, **extra}


def summary_line(stage: str, report: dict) -> str:
    """The one line a stage prints about a row it evaluated."""
    m = report["mean"]
    return (f"{stage}: AbsRel {m['abs_rel']:.3f} RMSE {m['rmse']:.3f} a1 {m['a1']:.3f}; "
            + background_line(m, report["background"]))
