"""The fast SSIM and photometric-error kernels the training loss runs on, apart from the loss itself.

:mod:`uwdepth.method.losses` says what the paper's loss is; this module makes it fast on a CPU:
SSIM over 3x3 windows as depthwise box filters on regrouped planes, and the photometric error
alpha * L1 + (1 - alpha) * SSIM as one autograd function with a hand-written backward
(docs/speed.md#why-the-step-looks-the-way-it-does). tests/test_ssim_kernel.py checks both against
autograd and against Monodepth2's separate pools.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

__all__ = ["box_filter", "ssim_loss", "fused_photometric_error"]

SSIM_C1, SSIM_C2 = 0.01**2, 0.03**2


def _grouped_planes(planes: int, channels: int) -> int:
    """Channels per depthwise-convolution call for `planes` independent planes: oneDNN runs
    groups of a multiple of 16 fastest (reports/bench.md), so regroup where they divide."""
    return next((g for g in (144, 96, 48, 16) if planes % g == 0), channels)


def box_filter(x: torch.Tensor, kernel: int) -> torch.Tensor:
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


def fused_photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float) -> torch.Tensor:
    """alpha * L1 + (1 - alpha) * SSIM loss per pixel through :class:`_PhotometricError` (L1 alone
    at alpha 1), in float32 under autocast, since its backward runs without it.

    pred: [N,B,3,H,W] in [0,1]; target: [B,3,H,W] in [0,1], taking no gradient. Returns [N,B,1,H,W].
    """
    if torch.is_autocast_enabled(pred.device.type):
        def upcast(t):
            return t.float() if t.dtype in (torch.float16, torch.bfloat16) else t

        with torch.autocast(pred.device.type, enabled=False):
            return fused_photometric_error(upcast(pred), upcast(target), alpha)
    if alpha == 1.0:
        return (pred - target).abs().mean(2, keepdim=True)
    return _PhotometricError.apply(pred, target, alpha)
