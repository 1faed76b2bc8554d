"""The training losses: Monodepth2's recipe plus the paper's LVW weighting and L_corr.

Every function is pure (tensors in, tensors out) so each can be unit-tested with
hand-computed values; :func:`self_supervised_loss` combines them for a batch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from uwdepth.config import LossConfig

__all__ = ["ssim_loss", "photometric_error", "local_variation_weight", "correlation_loss",
           "smoothness_loss", "self_supervised_loss"]

SSIM_C1, SSIM_C2 = 0.01**2, 0.03**2


def _box_filter(x: torch.Tensor, kernel: int) -> torch.Tensor:
    """Mean over a kernel x kernel window with reflection padding; keeps [B,C,H,W].

    A depthwise convolution: on CPU oneDNN runs it forward and backward several times faster
    than ``avg_pool2d`` with stride 1, and faster still with channels in groups of a multiple of
    16, so the B*C independent planes are regrouped that way where they divide (reports/bench.md).
    Windows above 3x3 (LVW's 25x25) are two 1-D passes, 2k instead of k^2 multiply-adds per
    pixel, the same mean up to rounding.
    """
    b, c, h, w = x.shape
    group = next((g for g in (144, 96, 48, 16) if (b * c) % g == 0), c)
    pad = kernel // 2
    padded = F.pad(x.reshape(-1, group, h, w), (pad, pad, pad, pad), mode="reflect")
    if kernel <= 3:
        weight = torch.full((group, 1, kernel, kernel), 1.0 / kernel**2, dtype=x.dtype, device=x.device)
        return F.conv2d(padded, weight, groups=group).reshape(b, c, h, w)
    column = torch.full((group, 1, kernel, 1), 1.0 / kernel, dtype=x.dtype, device=x.device)
    return F.conv2d(F.conv2d(padded, column, groups=group), column.transpose(2, 3), groups=group).reshape(b, c, h, w)


class _SsimFromMoments(torch.autograd.Function):
    """(1 - SSIM) / 2 clamped to [0, 1] from local moments, with a hand-written backward.

    Autograd would record about thirty full-size elementwise ops here, the largest share of a
    default step at one thread (README, Speed); this is one pass each way. The gradient flows to
    the predictions' moments only: the target's take none (see :func:`ssim_loss`).
    mu_x, xx, xy: [N,B,C,H,W]; mu_y, yy: [B,C,H,W]. Returns [N,B,C,H,W].
    """

    @staticmethod
    def forward(ctx, mu_x, xx, xy, mu_y, yy):
        mu_y2 = mu_y * mu_y
        mu_xy = mu_x * mu_y
        mu_x2 = mu_x * mu_x
        a1 = (2 * mu_xy).add_(SSIM_C1)  # 2 mu_x mu_y + C1
        a2 = (xy - mu_xy).mul_(2).add_(SSIM_C2)  # 2 sigma_xy + C2
        b1 = mu_x2 + (mu_y2 + SSIM_C1)  # mu_x^2 + mu_y^2 + C1
        b2 = (xx - mu_x2).add_(yy - mu_y2 + SSIM_C2)  # sigma_x + sigma_y + C2
        denominator = b1 * b2
        ssim = a1 * a2 / denominator
        ctx.save_for_backward(mu_x, mu_y, a1, a2, b1, b2, denominator, ssim)
        return ((1 - ssim) / 2).clamp_(0, 1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        mu_x, mu_y, a1, a2, b1, b2, denominator, ssim = ctx.saved_tensors
        loss = (1 - ssim) / 2
        # d loss / d ssim = -1/2 where the clamp passes it (bounds included, as torch.clamp's)
        g = grad * ((loss >= 0) & (loss <= 1)) * -0.5 / denominator
        grad_xy = 2 * a1 * g
        grad_xx = -ssim * b1 * g
        grad_mu_x = 2 * g * (mu_y * (a2 - a1) - ssim * mu_x * (b2 - b1))
        return grad_mu_x, grad_xx, grad_xy, None, None


def ssim_loss(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(1 - SSIM) / 2 over 3x3 windows, clamped to [0, 1], per pixel and channel.

    x: [B,C,H,W] or [N,B,C,H,W] in [0,1] (N predictions of the same targets); y: [B,C,H,W]
    in [0,1], shared by all N, taking no gradient (a target frame). Returns x's shape. The
    target's two local moments are pooled once, not once per prediction, and each side's moments
    in one call over stacked channels.
    """
    if y.requires_grad:
        raise ValueError("ssim_loss: the target y takes no gradient; detach it")
    c, (h, w) = x.shape[-3], x.shape[-2:]
    preds = x.reshape(-1, *y.shape)  # [N,B,C,H,W]
    n = preds.shape[0]
    mu_y, yy = _box_filter(torch.cat([y, y * y], 1), 3).split(c, dim=1)
    stacked = torch.cat([preds, preds * preds, preds * y], 2).reshape(n * y.shape[0], 3 * c, h, w)
    mu_x, xx, xy = _box_filter(stacked, 3).reshape(n, -1, 3 * c, h, w).split(c, dim=2)
    return _SsimFromMoments.apply(mu_x, xx, xy, mu_y, yy).reshape(x.shape)


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float) -> torch.Tensor:
    """Per-pixel reprojection error alpha * L1 + (1 - alpha) * SSIM loss.

    pred: [B,3,H,W] or [N,B,3,H,W] in [0,1]; target: [B,3,H,W] in [0,1], shared by all N.
    Returns [B,1,H,W] or [N,B,1,H,W]. Monodepth2 uses alpha = 0.15; the paper argues for 0.1
    underwater, where L1 is swamped by lighting changes.
    """
    channel = pred.dim() - 3
    l1 = (pred - target).abs().mean(channel, keepdim=True)
    if alpha == 1.0:
        return l1
    return alpha * l1 + (1 - alpha) * ssim_loss(pred, target).mean(channel, keepdim=True)


def local_variation_weight(img: torch.Tensor, kernel: int = 25, normalize: str = "image",
                           mean_one: bool = False) -> torch.Tensor:
    """LVW: local variance E[x^2] - E[x]^2 over kernel x kernel windows, min-max normalised.

    Texture-less open water has near-zero local variance, so its unreliable
    reprojection errors get little weight. img: [B,3,H,W] in [0,1]; the variance is
    computed per channel and averaged. normalize: "image" (each image to [0,1]) or
    "batch" (one min and max over the whole batch, as the authors' code). mean_one: rescale each
    image's weights to mean 1, a control that keeps LVW's pattern but not the shrinking of the
    reprojection term against smoothness that sparse weights cause. Returns [B,1,H,W].
    """
    moments = _box_filter(torch.cat([img, img * img], 1), kernel)
    mean, mean_sq = moments.split(img.shape[1], dim=1)
    variance = (mean_sq - mean * mean).clamp_min(0).mean(1, keepdim=True)
    if normalize == "batch":
        lo, hi = variance.min(), variance.max()
    elif normalize == "image":
        flat = variance.flatten(1)
        lo = flat.min(1).values.view(-1, 1, 1, 1)
        hi = flat.max(1).values.view(-1, 1, 1, 1)
    else:
        raise ValueError(f"normalize must be 'image' or 'batch', got {normalize!r}")
    weight = (variance - lo) / (hi - lo).clamp_min(1e-12)
    if mean_one:
        weight = weight / weight.mean((1, 2, 3), keepdim=True).clamp_min(1e-12)
    return weight


def correlation_loss(depth: torch.Tensor, prior: torch.Tensor, reduce: str = "image",
                     valid: torch.Tensor | None = None) -> torch.Tensor:
    """L_corr = 1 - Pearson(depth, prior), the ULAP prior as weak supervision.

    depth: [B,1,H,W] predicted depth; prior: [B,1,H,W] u = max(B,G) - R of the
    un-augmented target; valid: optional [B,1,H,W] bool (default depth > 0).
    reduce: "image" (mean over images of the per-image correlation) or "batch" (one
    correlation over all pixels of the batch, as the authors' code). Returns a scalar.
    """
    if valid is None:
        valid = depth > 0
    valid = valid.to(depth.dtype)
    if reduce == "batch":
        depth, prior, valid = depth.reshape(1, -1), prior.reshape(1, -1), valid.reshape(1, -1)
    elif reduce == "image":
        depth, prior, valid = depth.flatten(1), prior.flatten(1), valid.flatten(1)
    else:
        raise ValueError(f"reduce must be 'image' or 'batch', got {reduce!r}")
    count = valid.sum(1).clamp_min(1)
    dc = (depth - (depth * valid).sum(1, keepdim=True) / count[:, None]) * valid
    pc = (prior - (prior * valid).sum(1, keepdim=True) / count[:, None]) * valid
    r = (dc * pc).sum(1) / ((dc * dc).sum(1) * (pc * pc).sum(1)).sqrt().clamp_min(1e-12)
    return (1 - r).mean()


def smoothness_loss(disp: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of mean-normalised disparity (Monodepth2).

    disp: [B,1,h,w]; img: [B,3,h,w] at the same size. Returns a scalar.
    """
    disp = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    grad_disp_x = (disp[:, :, :, :-1] - disp[:, :, :, 1:]).abs()
    grad_disp_y = (disp[:, :, :-1, :] - disp[:, :, 1:, :]).abs()
    grad_img_x = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, keepdim=True)
    grad_img_y = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, keepdim=True)
    return (grad_disp_x * torch.exp(-grad_img_x)).mean() + (grad_disp_y * torch.exp(-grad_img_y)).mean()


def self_supervised_loss(warped: torch.Tensor, sources: torch.Tensor, target: torch.Tensor,
                         disps: list[torch.Tensor], depth0: torch.Tensor, prior: torch.Tensor, *,
                         config: LossConfig, noise: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Monodepth2's per-pixel minimum reprojection with automasking, averaged over scales.

    warped: [S,F,B,3,H,W] sources warped into the target at each of S scales (F sources);
    sources: [F,B,3,H,W] un-warped sources (identity reprojection for automasking);
    target: [B,3,H,W]; disps: S tensors [B,1,H/2^s,W/2^s]; depth0: [B,1,H,W] scale-0 depth;
    prior: [B,1,H,W] ULAP of the un-augmented target; noise: [F,B,1,H,W] tie-breaking
    noise for the identity losses (Monodepth2 adds randn * 1e-5); config: the row's loss, its LVW
    window already at the training resolution (:func:`uwdepth.config.loss_at_resolution`).
    Returns a dict with "loss" (the total) and every term, all scalars.
    """
    S, n_src, B = warped.shape[:3]
    h, w = target.shape[-2:]
    # One photometric call for every warped source and, for automasking, every un-warped one.
    preds = torch.cat([sources.unsqueeze(0), warped]) if config.automask else warped
    errors = photometric_error(preds.reshape(-1, B, 3, h, w), target, config.alpha).reshape(-1, n_src, B, h, w)
    reprojection = errors[-S:]
    lvw_cfg = config.lvw
    lvw = (local_variation_weight(target, lvw_cfg.kernel, lvw_cfg.normalize, lvw_cfg.mean_one)[:, 0]
           if lvw_cfg.enabled else None)
    if lvw is not None:
        reprojection = reprojection * lvw
    candidates = [reprojection]
    if config.automask:
        identity = errors[:1]
        if noise is not None:
            identity = identity + noise.reshape(1, n_src, B, h, w)
        if lvw is not None and lvw_cfg.weight_identity:
            identity = identity * lvw
        candidates.insert(0, identity.expand(S, n_src, B, h, w))
    per_pixel = torch.cat(candidates, 1).min(1).values  # [S,B,H,W]
    reprojection_term = per_pixel.mean()

    smooth = torch.zeros((), dtype=target.dtype, device=target.device)
    for s, disp in enumerate(disps):
        colour = target if disp.shape[-2:] == (h, w) else F.interpolate(target, size=disp.shape[-2:], mode="area")
        smooth = smooth + smoothness_loss(disp, colour) / (2**s)
    smooth_term = config.smoothness * smooth / S

    terms = {"reprojection": reprojection_term, "smoothness": smooth_term}
    total = reprojection_term + smooth_term
    if config.corr.enabled:
        corr = correlation_loss(depth0, prior, config.corr.reduce)
        terms["corr"] = corr
        total = total + config.corr.weight * corr
    terms["loss"] = total
    return terms
