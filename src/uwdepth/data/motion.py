"""The frame step from measured motion: how many frames apart training neighbours should be.

Self-supervision needs parallax: too small a gap gives no motion to learn depth from, too large
a gap breaks brightness constancy underwater (the paper's Fig. 3). The step is chosen by
measuring the median optical flow (OpenCV's DIS) between frames a step apart, for increasing
steps, in pixels of the training resolution, and taking the step whose flow is closest to a
target, up to the first step that reaches it.

The flow is measured on frames larger than a small training size (up to MEASURE_WIDTH wide, never
above the footage's own size) and scaled down: on a 64-pixel-wide frame DIS loses track of
motions of a few pixels, and its flow stops growing with the step.
"""

from __future__ import annotations

import cv2
import numpy as np

from uwdepth.errors import UwdepthError

MAX_STEP = 30
MEASURE_WIDTH = 320  # the widest frame the flow is measured on


def _grey(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    return cv2.cvtColor(cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)


def median_flow(a: np.ndarray, b: np.ndarray) -> float:
    """Median optical-flow magnitude in pixels from grey frame a to grey frame b (uint8 [H,W])."""
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(np.ascontiguousarray(a), np.ascontiguousarray(b), None)
    return float(np.median(np.linalg.norm(flow, axis=2)))


def measuring_scale(frame_width: int, width: int) -> float:
    """How many times larger than the training width (>= 1) the flow is measured."""
    return max(1.0, min(frame_width, MEASURE_WIDTH) / width)


def flow_by_step(frames: list[np.ndarray], width: int, height: int, target_px: float, pairs: int = 8,
                 *, max_step: int = MAX_STEP) -> dict[int, float]:
    """Median flow in pixels at width x height between frames `step` apart, step = 1, 2, ...
    until the flow reaches the target, the sequence runs out, or max_step. frames: RGB uint8
    [H,W,3] in temporal order. Returns {step: median flow over up to `pairs` evenly spaced pairs}."""
    if not frames:
        raise UwdepthError("0 frames: too few to measure motion (need at least 2)")
    scale = measuring_scale(frames[0].shape[1], width)
    grey = [_grey(f, round(width * scale), round(height * scale)) for f in frames]
    measured: dict[int, float] = {}
    for step in range(1, min(max_step, len(grey) - 1) + 1):
        starts = np.unique(np.linspace(0, len(grey) - 1 - step, num=min(pairs, len(grey) - step)).astype(int))
        flow = np.median([median_flow(grey[i], grey[i + step]) for i in starts]) / scale
        measured[step] = round(float(flow), 3)
        if measured[step] >= target_px:
            break
    if not measured:
        raise UwdepthError(f"{len(frames)} frames: too few to measure motion (need at least 2)")
    return measured


def choose_step(measured: dict[int, float], target_px: float) -> int:
    """The step whose measured flow is closest to the target (the smaller step on a tie), among
    the steps up to the first that reaches it. Beyond that step the flow of a short or fast
    sequence can fall again as DIS loses track, and a far larger step could match by chance."""
    first = next((step for step in sorted(measured) if measured[step] >= target_px), max(measured))
    return min((step for step in measured if step <= first), key=lambda step: (abs(measured[step] - target_px), step))


def auto_step(frames: list[np.ndarray], width: int, height: int, target_px: float) -> dict:
    """Measure and choose: {"target_px", "training_size", "measured_at", "flow_px_by_step", "chosen"}."""
    measured = flow_by_step(frames, width, height, target_px)
    scale = measuring_scale(frames[0].shape[1], width)
    return {"target_px": target_px, "training_size": [width, height],
            "measured_at": [round(width * scale), round(height * scale)],
            "flow_px_by_step": {str(k): v for k, v in measured.items()}, "chosen": choose_step(measured, target_px)}
