"""A 2-D convolution whose weight gradient on small feature maps is one matrix product.

On CPU, oneDNN's weight-gradient kernel is slow when the gradient reduces over few output
positions and many weight rows, worst on channels_last tensors: ResNet-18's last stage at 64x96
input (512 channels on a 2x3 map, batch 8) runs several times faster as an unfold and one GEMM
(docs/speed.md#why-the-step-looks-the-way-it-does; reports/bench.md times the whole step with and
without it). :class:`Conv2d` takes that route
only for such shapes and is ``torch.nn.Conv2d`` everywhere else: same parameters, same state-dict
keys, same forward. The gradients differ from oneDNN's by rounding only. Symbolic tracing
(torch.fx) and forward-mode AD are not supported on the route; nothing here uses them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["Conv2d", "prefers_matmul_weight_grad", "runs_channels_last", "MATMUL_RATIO_CHANNELS_LAST",
           "MATMUL_RATIO_CONTIGUOUS"]

# The matrix product wins once the weight rows (C_in*kh*kw) are at least this many times the
# positions the gradient sums over (B*H_out*W_out). Timed layer by layer over every convolution of
# the ResNet-18 networks (widths 0.25 and 1, batch 8, 96x64) and HRNet-18 at 128x96 on a 2-core AMD
# EPYC. channels_last, as training runs them: with 1 their weight gradients take 22 instead of
# 29 ms (width 0.25, one thread) and 195 instead of 231 ms (width 1, against 32); any threshold from
# 0.5 to 8 is within 5 % of that. Contiguous (NCHW) tensors, whose patches need an im2col: 1 is
# slower than 32 (170 against 143 ms at width 1, two threads), so they keep 32.
MATMUL_RATIO_CHANNELS_LAST = 1
MATMUL_RATIO_CONTIGUOUS = 32


def _strictly_channels_last(t: torch.Tensor) -> bool:
    return t.is_contiguous(memory_format=torch.channels_last) and not t.is_contiguous()


def runs_channels_last(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether a convolution's operands are stored channels_last: its weight, or, for a 1x1
    weight (stored alike both ways), its input x."""
    if weight.is_contiguous() and weight.is_contiguous(memory_format=torch.channels_last):
        return _strictly_channels_last(x)
    return _strictly_channels_last(weight)


def prefers_matmul_weight_grad(x_shape: torch.Size, weight_shape: torch.Size, out_hw: tuple[int, int],
                               channels_last: bool) -> bool:
    """Whether the unfold+GEMM weight gradient beats oneDNN's for this shape and layout.

    x_shape: [B,C,H,W]; weight_shape: [O,C,kh,kw]; out_hw: the output's (H_out, W_out)."""
    rows = weight_shape[1] * weight_shape[2] * weight_shape[3]
    positions = x_shape[0] * out_hw[0] * out_hw[1]
    return rows >= (MATMUL_RATIO_CHANNELS_LAST if channels_last else MATMUL_RATIO_CONTIGUOUS) * positions


def _weight_grad(grad: torch.Tensor, x: torch.Tensor, weight: torch.Tensor, stride, padding) -> torch.Tensor:
    """The convolution's weight gradient as one GEMM over every output position.

    grad: [B,O,H_out,W_out]; x: [B,C,H,W]; weight: [O,C,kh,kw]. Returns [O,C,kh,kw] in the
    weight's own memory layout: a channels_last convolution (:func:`runs_channels_last`) gets its
    gradient built as [O, kh*kw*C] directly, since converting a contiguous one costs as much as
    the GEMM, and its patches gathered without an im2col.
    """
    b, o = grad.shape[:2]
    kh, kw = weight.shape[-2:]
    grad_rows = grad.reshape(b, o, -1).transpose(0, 1).reshape(o, -1)  # [O, B*L]
    if runs_channels_last(x, weight):
        padded = F.pad(x, (padding[1], padding[1], padding[0], padding[0]))
        patches = padded.unfold(2, kh, stride[0]).unfold(3, kw, stride[1])  # [B,C,H_out,W_out,kh,kw]
        cols = patches.permute(0, 2, 3, 4, 5, 1).reshape(grad_rows.shape[1], -1)  # [B*L, kh*kw*C]
        return (grad_rows @ cols).view(o, kh, kw, -1).permute(0, 3, 1, 2)
    cols = F.unfold(x, (kh, kw), padding=padding, stride=stride)  # [B, C*kh*kw, L]
    return (grad_rows @ cols.transpose(1, 2).reshape(-1, cols.shape[1])).reshape(weight.shape)


class _MatmulWeightGradConv(torch.autograd.Function):
    """conv2d (groups 1, dilation 1) whose backward computes the weight gradient as
    grad_out [O, B*L] @ the input's patches [B*L, C*kh*kw] ([B*L, kh*kw*C] for a channels_last
    weight, see :func:`_weight_grad`); the input gradient stays oneDNN's."""

    @staticmethod
    def forward(ctx, x, weight, bias, stride, padding):
        ctx.save_for_backward(x, weight)
        ctx.stride, ctx.padding, ctx.has_bias = stride, padding, bias is not None
        return F.conv2d(x, weight, bias, stride, padding)

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.ops.aten.convolution_backward(
                grad, x, weight, None, list(ctx.stride), list(ctx.padding), [1, 1], False, [0, 0], 1,
                [True, False, False])[0]
        if ctx.needs_input_grad[1]:
            grad_w = _weight_grad(grad, x, weight, ctx.stride, ctx.padding)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = grad.sum((0, 2, 3))
        return grad_x, grad_w, grad_b, None, None


class Conv2d(nn.Conv2d):
    """``nn.Conv2d`` that trains with the matrix-product weight gradient where that is faster
    (:func:`prefers_matmul_weight_grad`): CPU, fp32 without autocast, zero padding, groups and
    dilation 1. Inference, export and GPUs run ``nn.Conv2d`` itself.

    x: [B,in_channels,H,W] -> [B,out_channels,H_out,W_out]
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._matmul_backward(x):
            return _MatmulWeightGradConv.apply(x, self.weight, self.bias, self.stride, self.padding)
        return super().forward(x)

    def _matmul_backward(self, x: torch.Tensor) -> bool:
        if not (torch.is_grad_enabled() and self.weight.requires_grad and x.device.type == "cpu"
                and x.dtype == torch.float32 and self.groups == 1 and self.dilation == (1, 1)
                and self.padding_mode == "zeros" and not isinstance(self.padding, str)):
            return False
        if torch.is_autocast_enabled("cpu") or torch.jit.is_tracing():
            return False
        out_hw = tuple((size + 2 * pad - k) // step + 1
                       for size, pad, k, step in zip(x.shape[-2:], self.padding, self.kernel_size, self.stride))
        return prefers_matmul_weight_grad(x.shape, self.weight.shape, out_hw, runs_channels_last(x, self.weight))
