"""Batch normalisation that can keep the statistics of batches stacked into one call apart."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch
from torch import nn

__all__ = ["SplitBatchNorm2d", "split_batches"]


class SplitBatchNorm2d(nn.BatchNorm2d):
    """``nn.BatchNorm2d`` that can normalise equal slices of its batch each by its own statistics.

    With ``splits`` > 1 (set by :func:`split_batches`), wherever batch statistics are used (training,
    or no running averages), a batch of ``splits * B`` is normalised as ``splits`` calls of ``B``
    would be, the running averages updated slice by slice in order. So stacking the pose network's
    two frame pairs into one call changes nothing but rounding. Same parameters, buffers and
    state-dict keys as ``nn.BatchNorm2d``.

    x: [splits*B,C,H,W] -> [splits*B,C,H,W]
    """

    splits = 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.splits == 1 or not (self.training or self.running_mean is None):
            return super().forward(x)
        if x.shape[0] % self.splits:
            raise ValueError(f"a batch of {x.shape[0]} does not split into {self.splits} equal batches")
        return torch.cat([super(SplitBatchNorm2d, self).forward(part) for part in x.chunk(self.splits)])


@contextmanager
def split_batches(module: nn.Module, splits: int) -> Iterator[None]:
    """Within the block, every :class:`SplitBatchNorm2d` in ``module`` treats its input as
    ``splits`` stacked batches of equal size."""
    if splits < 1:
        raise ValueError(f"splits must be >= 1, got {splits}")
    layers = [layer for layer in module.modules() if isinstance(layer, SplitBatchNorm2d)]
    before = [layer.splits for layer in layers]
    for layer in layers:
        layer.splits = splits
    try:
        yield
    finally:
        for layer, value in zip(layers, before):
            layer.splits = value
