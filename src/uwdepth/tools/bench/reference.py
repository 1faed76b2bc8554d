"""The benchmark's references: the training loss, the homomorphic filter and the renderer's ray
march written the plain way.

The project's fast paths are timed against these and must agree with them (tests/test_bench.py,
tests/test_losses.py, tests/test_synthetic.py): a loop over scales and sources, one pose-net call
per source, separate SSIM pools, the filter rebuilt on every call, each crossing bisected in the
step that found it.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from uwdepth.config import LossConfig, ModelConfig
from uwdepth.data import augment
from uwdepth.method.geometry import pose_from_parameters
from uwdepth.method.losses import correlation_loss, smoothness_loss
from uwdepth.models import disp_to_depth


def reference_ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Monodepth2's SSIM loss, five separate pools. x, y: [B,C,H,W]; returns [B,C,H,W]."""
    pad = torch.nn.ReflectionPad2d(1)
    pool = torch.nn.AvgPool2d(3, 1)
    x, y = pad(x), pad(y)
    mx, my = pool(x), pool(y)
    sx, sy, sxy = pool(x * x) - mx**2, pool(y * y) - my**2, pool(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return torch.clamp((1 - (2 * mx * my + c1) * (2 * sxy + c2) / ((mx**2 + my**2 + c1) * (sx + sy + c2))) / 2, 0, 1)


def _reference_photometric(pred, target, alpha):
    l1 = (target - pred).abs().mean(1, True)
    return alpha * l1 + (1 - alpha) * reference_ssim(pred, target).mean(1, True)


def _reference_lvw(img, kernel, normalize):
    pad = kernel // 2
    padded = F.pad(img, (pad, pad, pad, pad), mode="reflect")
    mean = F.avg_pool2d(padded, kernel, 1)
    var = (F.avg_pool2d(padded * padded, kernel, 1) - mean**2).clamp_min(0).mean(1, True)
    if normalize == "batch":
        return (var - var.min()) / (var.max() - var.min()).clamp_min(1e-12)
    flat = var.flatten(1)
    lo, hi = flat.min(1).values.view(-1, 1, 1, 1), flat.max(1).values.view(-1, 1, 1, 1)
    return (var - lo) / (hi - lo).clamp_min(1e-12)


def _reference_backproject(depth, inv_K):
    b, _, h, w = depth.shape  # the pixel grid is rebuilt on every call
    kw = {"dtype": depth.dtype, "device": depth.device}
    ys, xs = torch.meshgrid(torch.arange(h, **kw), torch.arange(w, **kw), indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(h * w, **kw)]).unsqueeze(0).repeat(b, 1, 1)
    cam = inv_K[:, :3, :3] @ pix * depth.view(b, 1, -1)
    return torch.cat([cam, torch.ones(b, 1, h * w, **kw)], 1)


def _reference_project(points, K, T, h, w):
    P = (K @ T)[:, :3, :]
    cam = P @ points
    pix = cam[:, :2] / (cam[:, 2:3] + 1e-7)
    pix = pix.view(-1, 2, h, w).permute(0, 2, 3, 1)
    pix = pix.clone()
    pix[..., 0] /= w - 1
    pix[..., 1] /= h - 1
    return (pix - 0.5) * 2


def reference_losses(depth_net, pose_net, batch: dict, loss: LossConfig, model: ModelConfig, *, frame_ids, noise):
    """The same loss as :func:`uwdepth.method.train.training_losses`, written the plain way:
    a loop over scales and sources, one pose-net call per source, separate SSIM pools."""
    inputs, targets = batch["inputs"], batch["targets"]
    B, _, _, H, W = inputs.shape
    outputs = depth_net(inputs[:, 0])
    poses = []
    for j, fid in enumerate(frame_ids[1:], start=1):
        pair = torch.cat([inputs[:, j], inputs[:, 0]], 1) if fid < 0 else torch.cat([inputs[:, 0], inputs[:, j]], 1)
        axis, trans = pose_net(pair)
        poses.append(pose_from_parameters(axis, trans, invert=fid < 0))
    target = targets[:, 0]
    reproj_total, smooth_total = 0.0, 0.0
    for s in range(4):
        disp = outputs[("disp", s)]
        up = F.interpolate(disp, (H, W), mode="bilinear", align_corners=False)
        _, depth = disp_to_depth(up, model.min_depth, model.max_depth)
        reprojections = []
        for j, T in enumerate(poses, start=1):
            grid = _reference_project(_reference_backproject(depth, batch["inv_K"]), batch["K"], T, H, W)
            warped = F.grid_sample(targets[:, j], grid, padding_mode="border", align_corners=True)
            reprojections.append(_reference_photometric(warped, target, loss.alpha))
        reprojection = torch.cat(reprojections, 1)
        identity = torch.cat([_reference_photometric(targets[:, j], target, loss.alpha)
                              for j in range(1, len(frame_ids))], 1) + noise[:, :, 0].transpose(0, 1)
        if loss.lvw.enabled:
            lvw = _reference_lvw(target, loss.lvw.kernel, loss.lvw.normalize)
            if loss.lvw.mean_one:
                lvw = lvw / lvw.mean((1, 2, 3), keepdim=True)
            reprojection = reprojection * lvw
            identity = identity * lvw if loss.lvw.weight_identity else identity
        candidates = [identity, reprojection] if loss.automask else [reprojection]
        reproj_total = reproj_total + torch.cat(candidates, 1).min(1).values.mean()
        colour = F.interpolate(target, size=disp.shape[-2:], mode="area") if s else target
        smooth_total = smooth_total + loss.smoothness * smoothness_loss(disp, colour) / 2**s
    total = (reproj_total + smooth_total) / 4
    if loss.corr.enabled:
        _, depth0 = disp_to_depth(outputs[("disp", 0)], model.min_depth, model.max_depth)
        total = total + loss.corr.weight * correlation_loss(depth0, batch["prior"], loss.corr.reduce)
    return total


def straightforward_homomorphic(rgb: np.ndarray, cutoff: float, order: int = 2) -> np.ndarray:
    """The filter as the authors' code computes it: full complex float64 FFT of each frame
    with fftshift, the filter rebuilt on every call (same maths as augment.homomorphic_filter)."""
    import cv2

    yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV).astype(np.float64)
    log_y = np.log(yuv[..., 0] / 255.0 + augment.LOG_EPS)
    h, w = log_y.shape
    v, u = np.meshgrid(np.arange(h) - h // 2, np.arange(w) - w // 2, indexing="ij")
    dist = np.sqrt((u / (w / 2)) ** 2 + (v / (h / 2)) ** 2)  # fractions of each axis's Nyquist frequency
    with np.errstate(divide="ignore"):
        H = 1.0 / (1.0 + (cutoff / dist) ** (2 * order))
    H[h // 2, w // 2] = 1.0
    spectrum = np.fft.fftshift(np.fft.fft2(log_y))
    filtered = np.real(np.fft.ifft2(np.fft.ifftshift(spectrum * H)))
    yuv[..., 0] = np.clip((np.exp(filtered) - augment.LOG_EPS) * 255.0, 0, 255)
    return cv2.cvtColor(np.round(yuv).astype(np.uint8), cv2.COLOR_YUV2RGB)


def plain_march(canyon, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """synthetic.march as first written: every ray gathered from the full arrays at each step, and
    each step's crossings bisected there and then. origin: [3]; dirs: [N,3]. Returns [N]."""
    from uwdepth.data.synthetic import MAX_RANGE_M

    n = len(dirs)
    t = np.full(n, 0.05)
    hit = np.full(n, np.inf)
    active = np.arange(n)
    last_step = np.zeros(n)
    top = float(canyon.height.max())
    for _ in range(160):
        if active.size == 0:
            break
        p = origin + t[active, None] * dirs[active]
        above = p[:, 2] - canyon.sample(canyon.height, p[:, 0], p[:, 1])
        inside = above <= 0
        if inside.any():
            idx = active[inside]
            lo, hi = t[idx] - last_step[inside], t[idx]
            for _ in range(8):
                mid = 0.5 * (lo + hi)
                q = origin + mid[:, None] * dirs[idx]
                below = q[:, 2] <= canyon.sample(canyon.height, q[:, 0], q[:, 1])
                hi = np.where(below, mid, hi)
                lo = np.where(below, lo, mid)
            hit[idx] = hi
        step = np.maximum(0.3 * above, 0.01)
        escaped = (t[active] > MAX_RANGE_M) | ((dirs[active, 2] > 0) & (p[:, 2] > top))
        keep = ~inside & ~escaped
        t[active] += step
        last_step = step[keep]
        active = active[keep]
    return np.where(hit <= MAX_RANGE_M, hit, np.inf)
