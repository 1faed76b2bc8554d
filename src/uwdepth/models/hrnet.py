"""HRNet-W18-style multi-branch encoder, as used by DiffNet.

HRNet keeps a high-resolution branch alive through the whole network and adds
one lower-resolution branch per stage; after every module the branches
exchange information ("multi-resolution fusion"), so each output sees both
fine detail and wide context.

Layout (channel counts at ``width=1``; strides relative to the input image):

====================  ========================================  ==========
part                  what it does                              output
====================  ========================================  ==========
stem conv1            3x3 stride-2 conv + BN + ReLU             64 @ /2  -> feature 0
stem conv2            3x3 stride-2 conv + BN + ReLU             64 @ /4
stage 1 (layer1)      Bottleneck blocks (expansion 4)           256 @ /4
transition1           256 -> branches [18 @ /4, 36 @ /8]
stage 2               HR module(s), 2 branches                  18, 36
transition2           new branch from the /8 one                + 72 @ /16
stage 3               HR module(s), 3 branches                  18, 36, 72
transition3           new branch from the /16 one               + 144 @ /32
stage 4               HR module(s), 4 branches                  18 @ /4 -> feature 1,
                                                                36 @ /8 -> feature 2,
                                                                72 @ /16 -> feature 3,
                                                                144 @ /32 -> feature 4
====================  ========================================  ==========

so ``num_ch_enc`` is ``[64, 18, 36, 72, 144]`` at width 1.

Depth of the network: the published HRNet-W18 uses 4 Bottlenecks in stage 1,
and (1, 4, 3) modules in stages 2/3/4 with 4 BasicBlocks per branch. To keep
CPU training and tests affordable the defaults here are slimmer: 2
Bottlenecks in stage 1 and a single module per stage with 2 BasicBlocks per
branch. The topology (branches, transitions, fusion after every module) is
the genuine HRNet one; pass ``stage1_blocks=4, stage_modules=(1, 4, 3),
blocks_per_branch=4`` to get the full-depth W18 layout.
"""

from __future__ import annotations

from typing import List, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .resnet import BasicBlock, conv1x1, conv3x3, init_conv_bn, normalize_image, scale_channels

# Branch widths of HRNet-W18 at width 1, from highest to lowest resolution.
HRNET_W18_BRANCH_CHANNELS = (18, 36, 72, 144)
HRNET_STEM_CHANNELS = 64


class Bottleneck(nn.Module):
    """ResNet bottleneck (1x1 reduce, 3x3, 1x1 expand x4) used in stage 1.

    x: [B,in_channels,H,W] -> [B,4*planes,H,W]
    """

    expansion = 4

    def __init__(self, in_channels: int, planes: int) -> None:
        super().__init__()
        out_channels = planes * self.expansion
        self.conv1 = conv1x1(in_channels, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv1x1(planes, out_channels)
        self.bn3 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if in_channels != out_channels:
            self.downsample = nn.Sequential(conv1x1(in_channels, out_channels), nn.BatchNorm2d(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + shortcut)


def conv_bn_relu(in_channels: int, out_channels: int, stride: int) -> nn.Sequential:
    """3x3 conv + BN + ReLU, the unit used by the stem and the transitions."""
    return nn.Sequential(
        conv3x3(in_channels, out_channels, stride),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class UpsampleFuse(nn.Module):
    """Bring a lower-resolution branch up to a higher-resolution one.

    A 1x1 conv matches the channel count at the cheap low resolution, then
    nearest-neighbour upsampling by ``2**scale_gap`` matches the size.

    x: [B,in_channels,H,W] -> [B,out_channels,H*2^gap,W*2^gap]
    """

    def __init__(self, in_channels: int, out_channels: int, scale_gap: int) -> None:
        super().__init__()
        self.conv = conv1x1(in_channels, out_channels)
        self.bn = nn.BatchNorm2d(out_channels)
        self.scale_factor = 2**scale_gap

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.interpolate(self.bn(self.conv(x)), scale_factor=self.scale_factor, mode="nearest")


def downsample_fuse(in_channels: int, out_channels: int, scale_gap: int) -> nn.Sequential:
    """Bring a higher-resolution branch down by ``2**scale_gap``.

    One stride-2 3x3 conv per halving; intermediate steps keep the source
    channel count and use ReLU, the last one switches to ``out_channels`` and
    skips the ReLU because the fused sum is rectified afterwards.
    x: [B,in_channels,H,W] -> [B,out_channels,H/2^gap,W/2^gap]
    """
    steps: List[nn.Module] = []
    for _ in range(scale_gap - 1):
        steps.append(conv_bn_relu(in_channels, in_channels, stride=2))
    steps.append(nn.Sequential(conv3x3(in_channels, out_channels, stride=2), nn.BatchNorm2d(out_channels)))
    return nn.Sequential(*steps)


class HighResolutionModule(nn.Module):
    """Parallel residual branches followed by all-to-all fusion.

    Branch ``i`` runs at stride ``4 * 2**i`` with ``channels[i]`` channels.
    forward(xs: list of [B,channels[i],H_i,W_i]) -> list of the same shapes,
    where output ``i`` = ReLU(sum over j of branch j resampled to branch i).
    """

    def __init__(self, channels: Sequence[int], blocks_per_branch: int) -> None:
        super().__init__()
        self.num_branches = len(channels)
        self.branches = nn.ModuleList(
            nn.Sequential(*[BasicBlock(c, c) for _ in range(blocks_per_branch)]) for c in channels
        )
        self.fuse_layers = nn.ModuleList()
        for target in range(self.num_branches):
            row = nn.ModuleList()
            for source in range(self.num_branches):
                if source == target:
                    row.append(nn.Identity())
                elif source > target:
                    row.append(UpsampleFuse(channels[source], channels[target], source - target))
                else:
                    row.append(downsample_fuse(channels[source], channels[target], target - source))
            self.fuse_layers.append(row)
        self.relu = nn.ReLU(inplace=False)

    def forward(self, xs: List[torch.Tensor]) -> List[torch.Tensor]:
        if len(xs) != self.num_branches:
            raise ValueError(f"expected {self.num_branches} branch inputs, got {len(xs)}")
        branch_out = [branch(x) for branch, x in zip(self.branches, xs)]
        fused = []
        for row in self.fuse_layers:
            total = row[0](branch_out[0])
            for source in range(1, self.num_branches):
                total = total + row[source](branch_out[source])
            fused.append(self.relu(total))
        return fused


class Transition(nn.Module):
    """Adapt the branch list between stages and spawn one new branch.

    Existing branches keep their resolution; a 3x3 conv is inserted only where
    the channel count changes (after stage 1). The new, lowest-resolution
    branch is a stride-2 conv from the previous lowest one.

    forward(xs: list of len(in_channels)) -> list of len(out_channels)
    """

    def __init__(self, in_channels: Sequence[int], out_channels: Sequence[int]) -> None:
        super().__init__()
        if len(out_channels) != len(in_channels) + 1:
            raise ValueError("a transition adds exactly one branch")
        self.adapters = nn.ModuleList()
        for c_in, c_out in zip(in_channels, out_channels):
            self.adapters.append(nn.Identity() if c_in == c_out else conv_bn_relu(c_in, c_out, stride=1))
        self.new_branch = conv_bn_relu(in_channels[-1], out_channels[-1], stride=2)

    def forward(self, xs: List[torch.Tensor]) -> List[torch.Tensor]:
        out = [adapter(x) for adapter, x in zip(self.adapters, xs)]
        out.append(self.new_branch(xs[-1]))
        return out


class HRNetEncoder(nn.Module):
    """HRNet-W18-style encoder returning a 5-level feature pyramid.

    Args:
        width: channel multiplier. Stem/stage-1 channels are rounded to a
            multiple of 8 (min 8), branch channels to a multiple of 4 (min 4);
            width 1 gives the exact W18 counts.
        stage1_blocks: Bottleneck blocks in stage 1.
        stage_modules: number of HR modules in stages 2, 3 and 4.
        blocks_per_branch: BasicBlocks per branch inside each HR module.

    forward(x: [B,3,H,W] in [0,1]) returns 5 features:
        0: [B,64w,H/2,W/2]     first stem conv
        1: [B,18w,H/4,W/4]     highest-resolution branch
        2: [B,36w,H/8,W/8]
        3: [B,72w,H/16,W/16]
        4: [B,144w,H/32,W/32]  lowest-resolution branch
    ``num_ch_enc`` lists those channel counts.
    """

    def __init__(
        self,
        width: float = 1.0,
        stage1_blocks: int = 2,
        stage_modules: Sequence[int] = (1, 1, 1),
        blocks_per_branch: int = 2,
        num_input_channels: int = 3,
    ) -> None:
        super().__init__()
        if len(stage_modules) != 3 or min(stage_modules) < 1:
            raise ValueError(f"stage_modules needs 3 positive counts (stages 2-4), got {stage_modules}")
        if stage1_blocks < 1 or blocks_per_branch < 1:
            raise ValueError("stage1_blocks and blocks_per_branch must be >= 1")
        stem = scale_channels(HRNET_STEM_CHANNELS, width)
        branch_channels = [scale_channels(c, width, divisor=4, minimum=4) for c in HRNET_W18_BRANCH_CHANNELS]
        self.num_ch_enc: List[int] = [stem] + branch_channels

        self.conv1 = conv3x3(num_input_channels, stem, stride=2)
        self.bn1 = nn.BatchNorm2d(stem)
        self.conv2 = conv3x3(stem, stem, stride=2)
        self.bn2 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)

        stage1_planes = stem
        stage1_out = stage1_planes * Bottleneck.expansion
        self.layer1 = nn.Sequential(
            Bottleneck(stem, stage1_planes),
            *[Bottleneck(stage1_out, stage1_planes) for _ in range(stage1_blocks - 1)],
        )

        # transition1 is special: it turns the single stage-1 stream into two
        # branches, so the "existing" branch also changes width.
        self.transition1 = Transition([stage1_out], branch_channels[:2])
        self.stage2 = self._make_stage(branch_channels[:2], stage_modules[0], blocks_per_branch)
        self.transition2 = Transition(branch_channels[:2], branch_channels[:3])
        self.stage3 = self._make_stage(branch_channels[:3], stage_modules[1], blocks_per_branch)
        self.transition3 = Transition(branch_channels[:3], branch_channels[:4])
        self.stage4 = self._make_stage(branch_channels[:4], stage_modules[2], blocks_per_branch)
        init_conv_bn(self)

    @staticmethod
    def _make_stage(channels: Sequence[int], num_modules: int, blocks_per_branch: int) -> nn.Sequential:
        """Chain ``num_modules`` HR modules; each passes a branch list on."""
        return nn.Sequential(*[HighResolutionModule(channels, blocks_per_branch) for _ in range(num_modules)])

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        half_res = self.relu(self.bn1(self.conv1(normalize_image(x))))
        quarter_res = self.relu(self.bn2(self.conv2(half_res)))
        stream = self.layer1(quarter_res)
        branches = self.stage2(self.transition1([stream]))
        branches = self.stage3(self.transition2(branches))
        branches = self.stage4(self.transition3(branches))
        return [half_res] + branches
