"""Zero-shot depth from a foundation model, a comparison row beside the trained ones: Depth
Anything V2 through `transformers` (the `foundation` extra), from weights in a local folder the
user names (eval.zero_shot.depth_anything; save_pretrained's layout, as a Hugging Face download
of depth-anything/Depth-Anything-V2-Small-hf has it). Nothing is downloaded.

Depth Anything predicts relative disparity, fixed up to a scale and a shift. The pipeline scores
every row by median scaling of 1 / disparity, which fits the scale but not the shift, so its
numbers here are what it knows without the shift fitted: a lower bound of the model's own
affine-aligned scores."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from uwdepth.errors import UwdepthError

DISPARITY_FLOOR = 1e-6  # of each frame's largest: ReLU heads predict 0 where they see nothing near


def _load(folder: Path):
    try:
        from transformers import AutoImageProcessor, AutoModelForDepthEstimation
        from transformers.utils import logging
    except ImportError:
        raise UwdepthError("eval.zero_shot.depth_anything: needs the transformers package; "
                           "pip install -e '.[foundation]'") from None
    if not (folder / "config.json").is_file():
        raise UwdepthError(f"{folder}: no config.json; name a folder saved by save_pretrained (a download of "
                           "depth-anything/Depth-Anything-V2-Small-hf, say)")
    logging.disable_progress_bar()
    try:
        model = AutoModelForDepthEstimation.from_pretrained(folder, local_files_only=True).eval()
        processor = AutoImageProcessor.from_pretrained(folder, local_files_only=True)
    except (OSError, ValueError) as err:
        raise UwdepthError(f"{folder}: not a depth model transformers can load ({str(err).splitlines()[0]})") from None
    return model, processor


def predict_disparity(frames: np.ndarray, folder: Path, batch_size: int = 4) -> np.ndarray:
    """Relative disparity of each frame, at the frame's size, on the CPU.

    frames: [N,H,W,3] uint8 RGB; folder: the model's save_pretrained folder, its image processor
    beside it (resizing and normalisation as the model was trained). Returns [N,H,W] float32 > 0."""
    model, processor = _load(Path(folder))
    h, w = frames.shape[1:3]
    out = []
    with torch.no_grad():
        for start in range(0, len(frames), batch_size):
            inputs = processor(images=list(frames[start:start + batch_size]), return_tensors="pt")
            disp = model(**inputs).predicted_depth[:, None].float()
            disp = F.interpolate(disp, size=(h, w), mode="bilinear", align_corners=False)[:, 0]
            floor = disp.flatten(1).amax(1).clamp_min(1e-12)[:, None, None] * DISPARITY_FLOOR
            out.append(torch.maximum(disp, floor).numpy())
    return np.concatenate(out).astype(np.float32)
