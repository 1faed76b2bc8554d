"""Camera geometry for view synthesis: back-projection, projection and pose parameters.

Pixel coordinates are 0..W-1 (pixel centres), as in Monodepth2; sampling uses
``align_corners=True`` so that the identity pose reproduces the source exactly.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F


@functools.lru_cache(maxsize=16)
def _pixel_grid(height: int, width: int, device: str, dtype: torch.dtype) -> torch.Tensor:
    """Homogeneous pixel coordinates [3, H*W], built once per size and device."""
    ys, xs = torch.meshgrid(torch.arange(height, dtype=dtype, device=device),
                            torch.arange(width, dtype=dtype, device=device), indexing="ij")
    return torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(height * width, dtype=dtype, device=device)])


def backproject(depth: torch.Tensor, inv_K: torch.Tensor) -> torch.Tensor:
    """Lift every pixel to a 3-D camera point.

    depth: [B,1,H,W] metres; inv_K: [B,3,3] or [B,4,4]. Returns [B,3,H*W].
    """
    b, _, h, w = depth.shape
    rays = inv_K[:, :3, :3] @ _pixel_grid(h, w, str(depth.device), depth.dtype)
    return rays * depth.reshape(b, 1, h * w)


def project(points: torch.Tensor, K: torch.Tensor, T: torch.Tensor, height: int, width: int,
            *, eps: float = 1e-7) -> torch.Tensor:
    """Move camera points by T, project with K, return a sampling grid in [-1, 1].

    points: [B,3,N] with N = H*W; K: [B,3,3] or [B,4,4]; T: [B,4,4] target-to-source.
    Returns [B,H,W,2] for ``grid_sample``.
    """
    moved = T[:, :3, :3] @ points + T[:, :3, 3:]
    cam = K[:, :3, :3] @ moved
    pix = cam[:, :2] / (cam[:, 2:3] + eps)
    pix = pix.reshape(points.shape[0], 2, height, width).permute(0, 2, 3, 1)
    scale = torch.tensor([2.0 / (width - 1), 2.0 / (height - 1)], dtype=pix.dtype, device=pix.device)
    return pix * scale - 1.0


def warp(source: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, inv_K: torch.Tensor,
         T: torch.Tensor) -> torch.Tensor:
    """Synthesise the target view from a source image.

    source: [B,C,H,W]; depth: [B,1,H,W] of the target; K, inv_K: [B,3|4,3|4];
    T: [B,4,4] target-to-source. Returns [B,C,H,W].
    """
    h, w = depth.shape[-2:]
    grid = project(backproject(depth, inv_K), K, T, h, w)
    return F.grid_sample(source, grid, mode="bilinear", padding_mode="border", align_corners=True)


def rotation_from_axis_angle(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. axis_angle: [B,3] (direction = axis, norm = angle). Returns [B,3,3]."""
    angle = axis_angle.norm(dim=1, keepdim=True).clamp_min(1e-7)
    x, y, z = (axis_angle / angle).unbind(1)
    c, s = torch.cos(angle[:, 0]), torch.sin(angle[:, 0])
    C = 1 - c
    return torch.stack([
        torch.stack([x * x * C + c, x * y * C - z * s, x * z * C + y * s], 1),
        torch.stack([y * x * C + z * s, y * y * C + c, y * z * C - x * s], 1),
        torch.stack([z * x * C - y * s, z * y * C + x * s, z * z * C + c], 1),
    ], 1)


def pose_from_parameters(axis_angle: torch.Tensor, translation: torch.Tensor, invert: bool = False) -> torch.Tensor:
    """The pose network's output as a rigid transform.

    axis_angle, translation: [B,3] (or [B,1,1,3]). invert: return the inverse transform
    (used for sources that precede the target, as Monodepth2 does). Returns [B,4,4].
    """
    axis_angle = axis_angle.reshape(-1, 3)
    translation = translation.reshape(-1, 3)
    R = rotation_from_axis_angle(axis_angle)
    t = translation.unsqueeze(2)
    if invert:
        R = R.transpose(1, 2)
        t = -R @ t
    T = torch.zeros(R.shape[0], 4, 4, dtype=R.dtype, device=R.device)
    T[:, :3, :3] = R
    T[:, :3, 3:] = t
    T[:, 3, 3] = 1
    return T
