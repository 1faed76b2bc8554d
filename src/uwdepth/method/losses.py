"""The training losses: Monodepth2's recipe plus the paper's LVW weighting and L_corr.

Every function is pure (tensors in, tensors out) so each can be unit-tested with
hand-computed values; :func:`self_supervised_loss` combines them for a batch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from uwdepth.config import LossConfig
from uwdepth.method.ssim import box_filter, fused_photometric_error, ssim_loss

__all__ = ["ssim_loss", "photometric_error", "local_variation_weight", "correlation_loss",
           "smoothness_loss", "reprojection_term", "smoothness_term", "self_supervised_loss"]


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float) -> torch.Tensor:
    """Per-pixel reprojection error alpha * L1 + (1 - alpha) * SSIM loss, channel means.

    pred: [B,3,H,W] or [N,B,3,H,W] in [0,1]; target: [B,3,H,W] in [0,1], shared by all N and
    taking no gradient. Returns [B,1,H,W] or [N,B,1,H,W]. Monodepth2 uses alpha = 0.15; the
    paper argues for 0.1 underwater, where L1 is swamped by lighting changes. The SSIM part and
    the backward run in the kernel, :func:`uwdepth.method.ssim.fused_photometric_error`.
    """
    if target.requires_grad:
        raise ValueError("photometric_error: the target takes no gradient; detach it")
    error = fused_photometric_error(pred.reshape(-1, *target.shape), target, alpha)
    return error.reshape(*pred.shape[:-3], 1, *pred.shape[-2:])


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
    moments = box_filter(torch.cat([img, img * img], 1), kernel)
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


def reprojection_term(warped: torch.Tensor, sources: torch.Tensor, target: torch.Tensor, config: LossConfig,
                      noise: torch.Tensor | None = None) -> torch.Tensor:
    """Monodepth2's per-pixel minimum reprojection, with the paper's LVW weights, averaged over scales.

    The candidates: each warped source's photometric error and, with automasking, each un-warped
    source's (the identity reprojection, plus tie-breaking noise). The per-pixel weights: LVW of
    the target, on the warped candidates (and on the identity ones where lvw.weight_identity).
    The reduction: the minimum over candidates per pixel, then the mean.
    warped: [S,F,B,3,H,W] (S scales, F sources); sources: [F,B,3,H,W]; target: [B,3,H,W];
    noise: [F,B,1,H,W] or None. Returns a scalar.
    """
    S, n_src, B = warped.shape[:3]
    h, w = target.shape[-2:]
    # One photometric call for every warped source; the un-warped ones depend on no parameter,
    # so they take no backward.
    reprojection = photometric_error(warped.reshape(-1, B, 3, h, w), target, config.alpha).reshape(S, n_src, B, h, w)
    lvw_cfg = config.lvw
    lvw = (local_variation_weight(target, lvw_cfg.kernel, lvw_cfg.normalize, lvw_cfg.mean_one)[:, 0]
           if lvw_cfg.enabled else None)
    if lvw is not None:
        reprojection = reprojection * lvw
    candidates = [reprojection]
    if config.automask:
        with torch.no_grad():
            identity = photometric_error(sources, target, config.alpha).reshape(1, n_src, B, h, w)
        if noise is not None:
            identity = identity + noise.reshape(1, n_src, B, h, w)
        if lvw is not None and lvw_cfg.weight_identity:
            identity = identity * lvw
        candidates.insert(0, identity.expand(S, n_src, B, h, w))
    return torch.cat(candidates, 1).min(1).values.mean()  # min over [S,K,B,H,W]'s candidates


def smoothness_term(disps: list[torch.Tensor], target: torch.Tensor, weight: float) -> torch.Tensor:
    """weight times the edge-aware smoothness of each scale's disparity, halved per scale, averaged
    over the S scales. disps: S tensors [B,1,H/2^s,W/2^s]; target: [B,3,H,W]. Returns a scalar."""
    h, w = target.shape[-2:]
    smooth = torch.zeros((), dtype=target.dtype, device=target.device)
    for s, disp in enumerate(disps):
        colour = target if disp.shape[-2:] == (h, w) else F.interpolate(target, size=disp.shape[-2:], mode="area")
        smooth = smooth + smoothness_loss(disp, colour) / (2**s)
    return weight * smooth / len(disps)


def self_supervised_loss(warped: torch.Tensor, sources: torch.Tensor, target: torch.Tensor,
                         disps: list[torch.Tensor], depth0: torch.Tensor, *, prior: torch.Tensor,
                         config: LossConfig, noise: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The row's loss: :func:`reprojection_term` + :func:`smoothness_term` + L_corr's weight times
    :func:`correlation_loss` (where the row turns it on).

    warped: [S,F,B,3,H,W] sources warped into the target at each of S scales (F sources);
    sources: [F,B,3,H,W] un-warped sources (identity reprojection for automasking);
    target: [B,3,H,W]; disps: S tensors [B,1,H/2^s,W/2^s]; depth0: [B,1,H,W] scale-0 depth;
    prior: [B,1,H,W] ULAP of the un-augmented target; noise: [F,B,1,H,W] tie-breaking
    noise for the identity losses (Monodepth2 adds randn * 1e-5); config: the row's loss, its LVW
    window already at the training resolution (:func:`uwdepth.config.loss_at_resolution`).
    Returns a dict with "loss" (the total) and every term, all scalars.
    """
    terms = {"reprojection": reprojection_term(warped, sources, target, config, noise),
             "smoothness": smoothness_term(disps, target, config.smoothness)}
    total = terms["reprojection"] + terms["smoothness"]
    if config.corr.enabled:
        terms["corr"] = correlation_loss(depth0, prior, config.corr.reduce)
        total = total + config.corr.weight * terms["corr"]
    terms["loss"] = total
    return terms
