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


def _grouped_planes(planes: int, channels: int) -> int:
    """Channels per depthwise-convolution call for `planes` independent planes: oneDNN runs
    groups of a multiple of 16 fastest (reports/bench.md), so regroup where they divide."""
    return next((g for g in (144, 96, 48, 16) if planes % g == 0), channels)


def _box_filter(x: torch.Tensor, kernel: int) -> torch.Tensor:
    """Mean over a kernel x kernel window with reflection padding; keeps [B,C,H,W].

    A depthwise convolution: on CPU oneDNN runs it forward and backward several times faster
    than ``avg_pool2d`` with stride 1, faster still over regrouped planes (:func:`_grouped_planes`).
    Windows above 3x3 (LVW's 25x25) are two 1-D passes, 2k instead of k^2 multiply-adds per
    pixel, the same mean up to rounding.
    """
    b, c, h, w = x.shape
    group = _grouped_planes(b * c, c)
    pad = kernel // 2
    padded = F.pad(x.reshape(-1, group, h, w), (pad, pad, pad, pad), mode="reflect")
    if kernel <= 3:
        weight = torch.full((group, 1, kernel, kernel), 1.0 / kernel**2, dtype=x.dtype, device=x.device)
        return F.conv2d(padded, weight, groups=group).reshape(b, c, h, w)
    column = torch.full((group, 1, kernel, 1), 1.0 / kernel, dtype=x.dtype, device=x.device)
    return F.conv2d(F.conv2d(padded, column, groups=group), column.transpose(2, 3), groups=group).reshape(b, c, h, w)


def _box3_valid(padded: torch.Tensor) -> torch.Tensor:
    """3x3 mean over a tensor already padded by one pixel: [P,C,H+2,W+2] -> [P,C,H,W]."""
    p, c, hp, wp = padded.shape
    group = _grouped_planes(p * c, c)
    weight = torch.full((group, 1, 3, 3), 1.0 / 9, dtype=padded.dtype, device=padded.device)
    return F.conv2d(padded.reshape(-1, group, hp, wp), weight, groups=group).reshape(p, c, hp - 2, wp - 2)


def _box3_valid_adjoint(grad: torch.Tensor) -> torch.Tensor:
    """The transpose of :func:`_box3_valid`: [P,C,H,W] -> [P,C,H+2,W+2].

    The box kernel is its own flip, so the transpose is the same mean over zero-padded windows:
    a forward convolution, which oneDNN runs several times faster than a transposed one.
    """
    p, c, h, w = grad.shape
    group = _grouped_planes(p * c, c)
    weight = torch.full((group, 1, 3, 3), 1.0 / 9, dtype=grad.dtype, device=grad.device)
    return F.conv2d(grad.reshape(-1, group, h, w), weight, padding=2, groups=group).reshape(p, c, h + 2, w + 2)


def _reflect1(x: torch.Tensor) -> torch.Tensor:
    """Reflection padding by one pixel: [...,C,H,W] -> [...,C,H+2,W+2]."""
    c, h, w = x.shape[-3:]
    return F.pad(x.reshape(-1, c, h, w), (1, 1, 1, 1), mode="reflect").reshape(*x.shape[:-2], h + 2, w + 2)


def _ssim_terms(xp: torch.Tensor, yp: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """SSIM over 3x3 windows and the factors its derivative needs, from padded images.

    xp: [N,B,C,H+2,W+2] (N predictions), yp: [B,C,H+2,W+2] (their shared target), both
    reflection-padded by one pixel. Padding the images, not the moments, pads three channels
    instead of nine; the products commute with it. The five local means are two calls, one per
    side, over stacked channels. Returns (mu_x, mu_y, a1, a2, b1, b2, ssim), mu_y [B,C,H,W] and
    the rest [N,B,C,H,W], where SSIM = a1 a2 / (b1 b2).
    """
    n, b, c, hp, wp = xp.shape
    mu_y, yy = _box3_valid(torch.cat([yp, yp * yp], 1)).split(c, dim=1)
    stacked = torch.cat([xp, xp * xp, xp * yp], 2).reshape(n * b, 3 * c, hp, wp)
    mu_x, xx, xy = _box3_valid(stacked).reshape(n, b, 3 * c, hp - 2, wp - 2).split(c, dim=2)
    mu_y2 = mu_y * mu_y
    mu_xy = mu_x * mu_y
    mu_x2 = mu_x * mu_x
    a1 = (2 * mu_xy).add_(SSIM_C1)  # 2 mu_x mu_y + C1
    a2 = (xy - mu_xy).mul_(2).add_(SSIM_C2)  # 2 sigma_xy + C2
    b1 = mu_x2 + (mu_y2 + SSIM_C1)  # mu_x^2 + mu_y^2 + C1
    b2 = (xx - mu_x2).add_(yy - mu_y2 + SSIM_C2)  # sigma_x + sigma_y + C2
    return mu_x, mu_y, a1, a2, b1, b2, a1 * a2 / (b1 * b2)


def ssim_loss(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(1 - SSIM) / 2 over 3x3 windows, clamped to [0, 1], per pixel and channel.

    x: [B,C,H,W] or [N,B,C,H,W] in [0,1] (N predictions of the same targets); y: [B,C,H,W]
    in [0,1], shared by all N, taking no gradient (a target frame). Returns x's shape.
    Autograd derives its backward; training's :func:`photometric_error` has its own.
    """
    if y.requires_grad:
        raise ValueError("ssim_loss: the target y takes no gradient; detach it")
    ssim = _ssim_terms(_reflect1(x.reshape(-1, *y.shape)), _reflect1(y))[-1]
    return ((1 - ssim) / 2).clamp(0, 1).reshape(x.shape)


class _PhotometricError(torch.autograd.Function):
    """alpha * L1 + (1 - alpha) * SSIM loss, channel means, with a hand-written backward.

    Autograd would record about forty full-size ops across the moments, SSIM and L1; this
    backward is about twenty, most in place, and one transposed box filter over all nine moment
    channels (docs/speed.md#why-the-step-looks-the-way-it-does). x: [N,B,C,H,W] predictions;
    y: [B,C,H,W] their target, taking no gradient. Returns [N,B,1,H,W].
    """

    @staticmethod
    def forward(ctx, x, y, alpha):
        xp, yp = _reflect1(x), _reflect1(y)
        mu_x, mu_y, a1, a2, b1, b2, ssim = _ssim_terms(xp, yp)
        diff = x - y
        error = alpha * diff.abs().mean(2, keepdim=True)
        error += (1 - alpha) * ((1 - ssim) / 2).clamp_(0, 1).mean(2, keepdim=True)
        ctx.save_for_backward(xp, yp, diff, mu_x, mu_y, a1, a2, b1, b2, ssim)
        ctx.alpha = alpha
        return error

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        with torch.autocast(grad.device.type, enabled=False):  # in the forward's precision, whoever calls it
            return _PhotometricError._backward(ctx, grad)

    @staticmethod
    def _backward(ctx, grad):
        xp, yp, diff, mu_x, mu_y, a1, a2, b1, b2, ssim = ctx.saved_tensors
        alpha, (n, b, c, h, w) = ctx.alpha, diff.shape
        # d error / d ssim = -(1 - alpha) / (2c) where the clamp passes (1 - ssim) / 2, i.e. ssim in
        # [-1, 1]; every moment's gradient below carries the factor 2 / (b1 b2), folded in here.
        scaled = ((ssim >= -1) & (ssim <= 1)) * (grad * (-(1 - alpha) / c)) / (b1 * b2)
        moments = torch.empty((n, b, 3 * c, h, w), dtype=grad.dtype, device=grad.device)
        grad_mu_x, grad_xx, grad_xy = moments.split(c, dim=2)
        mu_term = (a2 - a1).mul_(mu_y).sub_((b2 - b1).mul_(mu_x).mul_(ssim))  # mu_y (a2 - a1) - ssim mu_x (b2 - b1)
        torch.mul(mu_term, scaled, out=grad_mu_x)
        torch.mul(ssim, b1, out=grad_xx).mul_(scaled).mul_(-0.5)
        torch.mul(a1, scaled, out=grad_xy)
        padded = _box3_valid_adjoint(moments.reshape(n * b, 3 * c, h, w)).reshape(n, b, 3 * c, h + 2, w + 2)
        pad_mu_x, pad_xx, pad_xy = padded.split(c, dim=2)
        grad_xp = torch.addcmul(pad_mu_x, xp, pad_xx, value=2).addcmul_(yp, pad_xy)  # x^2 and x y's chain rule
        grad_x = torch.ops.aten.reflection_pad2d_backward(grad_xp.reshape(n * b, c, h + 2, w + 2),
                                                           diff.reshape(n * b, c, h, w), [1, 1, 1, 1])
        grad_x = grad_x.reshape(n, b, c, h, w).addcmul_(diff.sign(), grad, value=alpha / c)
        return grad_x, None, None


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float) -> torch.Tensor:
    """Per-pixel reprojection error alpha * L1 + (1 - alpha) * SSIM loss.

    pred: [B,3,H,W] or [N,B,3,H,W] in [0,1]; target: [B,3,H,W] in [0,1], shared by all N and
    taking no gradient. Returns [B,1,H,W] or [N,B,1,H,W]. Monodepth2 uses alpha = 0.15; the
    paper argues for 0.1 underwater, where L1 is swamped by lighting changes.
    """
    if target.requires_grad:
        raise ValueError("photometric_error: the target takes no gradient; detach it")
    if torch.is_autocast_enabled(pred.device.type):  # its backward runs without autocast: fp32 both ways
        def upcast(t):
            return t.float() if t.dtype in (torch.float16, torch.bfloat16) else t

        with torch.autocast(pred.device.type, enabled=False):
            return photometric_error(upcast(pred), upcast(target), alpha)
    if alpha == 1.0:
        return (pred - target).abs().mean(pred.dim() - 3, keepdim=True)
    error = _PhotometricError.apply(pred.reshape(-1, *target.shape), target, alpha)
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
    # One photometric call for every warped source; the un-warped ones (automasking's identity
    # reprojection) depend on no parameter, so they take no backward.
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
