"""Small image helpers shared by training previews, reports and the predict command."""

from __future__ import annotations

import numpy as np
from matplotlib import colormaps


def colorize(values: np.ndarray, vmin: float, vmax: float, cmap: str = "magma") -> np.ndarray:
    """Map [H,W] values to RGB uint8 [H,W,3] with a fixed colour scale (NaN -> black)."""
    scaled = np.clip((np.nan_to_num(values, nan=vmin) - vmin) / max(vmax - vmin, 1e-12), 0, 1)
    rgb = colormaps[cmap](scaled)[..., :3]
    rgb[~np.isfinite(values)] = 0
    return (rgb * 255).astype(np.uint8)


def preview_strip(rgb: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """Input frame beside its colourised disparity. rgb: [H,W,3] uint8; disp: [H,W]. Returns [H,2W,3]."""
    return np.concatenate([rgb, colorize(disp, 0.0, float(np.percentile(disp, 99)) or 1.0)], axis=1)
