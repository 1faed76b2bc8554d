"""Dataset diagnostics: how informative the ULAP prior is, and how much images move."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uwdepth import data as layout
from uwdepth.metrics import pearson
from uwdepth.physics import ulap_prior


def ulap_depth_correlation(frames: list[layout.Frame], max_frames: int = 60) -> float:
    """Pearson correlation between u = max(B,G) - R and ground-truth depth, pooled over the
    valid (depth > 0) pixels of up to max_frames evenly spaced frames. NaN without depth."""
    frames = [f for f in frames if f.depth is not None]
    if not frames:
        return float("nan")
    picked = frames[:: max(1, len(frames) // max_frames)]
    priors, depths = [], []
    for frame in picked:
        rgb = layout.read_rgb(frame.image).astype(np.float32) / 255.0
        depth = layout.read_depth(frame.depth, rgb.shape[:2])
        valid = depth > 0
        priors.append(ulap_prior(rgb, channel_axis=-1)[valid])
        depths.append(depth[valid])
    return pearson(np.concatenate(priors), np.concatenate(depths))


def read_poses(path: Path) -> dict[str, np.ndarray]:
    """Read a benchmark poses.txt: stem -> camera-to-world [4,4]."""
    poses = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        stem, *values = line.split()
        pose = np.eye(4)
        pose[:3] = np.asarray(values, dtype=np.float64).reshape(3, 4)
        poses[stem] = pose
    return poses


def mean_flow(depth: np.ndarray, K: np.ndarray, pose_a: np.ndarray, pose_b: np.ndarray) -> float:
    """Mean image motion (pixels) of frame a's valid pixels when seen from pose b.

    depth: [H,W] z-depth of frame a (0 = none); K: [3,3]; poses camera-to-world [4,4].
    """
    v, u = np.nonzero(depth > 0)
    if len(u) == 0:
        return float("nan")
    z = depth[v, u]
    pts = np.linalg.inv(K) @ np.stack([u + 0.5, v + 0.5, np.ones_like(z)]) * z
    a_to_b = np.linalg.inv(pose_b) @ pose_a
    moved = a_to_b[:3, :3] @ pts + a_to_b[:3, 3:4]
    proj = K @ moved
    in_front = proj[2] > 1e-6
    uv = proj[:2, in_front] / proj[2, in_front]
    return float(np.mean(np.linalg.norm(uv - np.stack([u + 0.5, v + 0.5])[:, in_front], axis=0)))


def scene_mean_flow(scene: layout.Scene, gap: int, samples: int = 10) -> float | None:
    """Mean flow between frames `gap` apart at the scene's native resolution, from the
    benchmark's ground-truth poses; None when the scene has no poses.txt."""
    pose_file = scene.root / "poses.txt"
    if not pose_file.exists() or len(scene.frames) <= gap:
        return None
    poses = read_poses(pose_file)
    K = scene.intrinsics.matrix()
    picks = np.linspace(0, len(scene.frames) - 1 - gap, num=min(samples, len(scene.frames) - gap)).astype(int)
    flows = []
    for i in picks:
        a, b = scene.frames[i], scene.frames[i + gap]
        depth = layout.read_depth(a.depth)
        flows.append(mean_flow(depth, K, poses[a.stem], poses[b.stem]))
    return float(np.nanmean(flows))


def dataset_summary(source: str, scenes: list[layout.Scene], split: dict[str, list[str]],
                    train_width: int) -> dict:
    """What reports/data.json records: counts per split and scene, ULAP-vs-depth correlation,
    and (for the benchmark) the mean image motion at the training resolution."""
    ids = {name: set(v) for name, v in split.items()}
    per_scene = {}
    for scene in scenes:
        entry = {name: sum(f.id in ids[name] for f in scene.frames) for name in layout.SPLITS}
        if scene.has_depth:
            entry["ulap_pearson"] = round(ulap_depth_correlation(scene.frames, max_frames=15), 4)
        flow = scene_mean_flow(scene, gap=1)
        if flow is not None:
            entry["mean_flow_px_train_res"] = round(flow * train_width / scene.intrinsics.width, 3)
        per_scene[scene.name] = entry
    test_frames = [f for s in scenes for f in s.frames if f.id in ids["test"]]
    summary = {
        "source": source,
        "counts": {name: len(v) for name, v in split.items()},
        "scenes": per_scene,
        "ulap_pearson_test": round(ulap_depth_correlation(test_frames), 4) if test_frames else None,
    }
    flows = [e["mean_flow_px_train_res"] for e in per_scene.values() if "mean_flow_px_train_res" in e]
    if flows:
        summary["mean_flow_px_train_res"] = round(float(np.mean(flows)), 3)
    return summary


def true_geometry_reprojection(scene: layout.Scene, target: int, source: int, alpha: float = 0.15,
                               use_twin: bool = False):
    """Photometric error of warping frame `source` into frame `target` with the ground-truth
    depth and poses (the benchmark's poses.txt). Returns (target rgb [H,W,3] in [0,1],
    error [H,W], valid [H,W] bool: pixels with depth that stay inside the source frame).
    None without poses."""
    import torch

    from uwdepth.geometry import backproject, project
    from uwdepth.losses import photometric_error

    pose_file = scene.root / "poses.txt"
    if not pose_file.exists():
        return None
    poses = read_poses(pose_file)
    a, b = scene.frames[target], scene.frames[source]

    def image(frame):
        path = scene.twin_image(frame) if use_twin else frame.image
        return layout.read_rgb(path).astype(np.float32) / 255.0

    tgt, src = image(a), image(b)
    depth = layout.read_depth(a.depth)
    K = np.eye(4, dtype=np.float32)
    K[:3, :3] = scene.intrinsics.matrix()
    # Pixel centres sit at +0.5 in the renderer and at integers in the warp: shift the principal point.
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    T = (np.linalg.inv(poses[b.stem]) @ poses[a.stem]).astype(np.float32)

    def t(x):
        return torch.from_numpy(np.ascontiguousarray(x))

    h, w = depth.shape
    with torch.no_grad():
        depth_t = t(np.maximum(depth, 1e-3))[None, None]
        inv_K = torch.linalg.inv(t(K))[None]
        grid = project(backproject(depth_t, inv_K), t(K)[None], t(T)[None], h, w)
        warped = torch.nn.functional.grid_sample(t(src).permute(2, 0, 1)[None], grid, padding_mode="border",
                                                 align_corners=True)
        error = photometric_error(warped, t(tgt).permute(2, 0, 1)[None], alpha)[0, 0].numpy()
        # Pixels that leave the source frame compare against clamped borders: keep only co-visible ones.
        inside = (grid.abs() <= 1).all(-1)[0].numpy()
    return tgt, error, (depth > 0) & inside


def frame_gap_errors(scene: layout.Scene, max_gap: int, samples: int = 8, alpha: float = 0.15) -> dict | None:
    """Mean true-geometry reprojection error over valid pixels against the frame gap,
    underwater and for the in-air twin (the paper's Fig. 3 argument). None without poses/twin."""
    if scene.twin_root is None or not (scene.root / "poses.txt").exists() or len(scene.frames) <= max_gap:
        return None
    gaps = list(range(1, max_gap + 1))
    picks = np.linspace(0, len(scene.frames) - 1 - max_gap, num=samples).astype(int)
    result = {"gaps": gaps, "underwater": [], "in_air": []}
    for gap in gaps:
        for key, twin in (("underwater", False), ("in_air", True)):
            errors = []
            for i in picks:
                _, err, valid = true_geometry_reprojection(scene, int(i), int(i) + gap, alpha, use_twin=twin)
                errors.append(float(err[valid].mean()))
            result[key].append(float(np.mean(errors)))
    return result


def most_background_frame(scene: layout.Scene, step: int = 10) -> int:
    """Index of the frame (every `step`-th, not the last) with the most open water: the best
    frame to show what LVW does. 0 when the scene has no masks."""
    best, best_share = 0, -1.0
    for i in range(0, len(scene.frames) - 1, step):
        frame = scene.frames[i]
        if frame.mask is None:
            continue
        depth = layout.read_depth(frame.depth) if frame.depth is not None else None
        share = float(layout.read_mask(frame.mask, depth.shape if depth is not None else (1, 1)).mean())
        if share > best_share:
            best, best_share = i, share
    return best
