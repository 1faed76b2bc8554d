"""HRNet-W18, the encoder of DiffNet, at its published depth and with its parameter names.

HRNet keeps a high-resolution branch alive through the whole network and adds one
lower-resolution branch per stage; after every module the branches exchange information
("multi-resolution fusion"), so each output sees both fine detail and wide context.

Layout at ``width=1`` (strides relative to the input image):

====================  =================================================  ==============
part                  what it does                                       output
====================  =================================================  ==============
stem conv1/bn1        3x3 stride-2 conv + BN + ReLU                      64 @ /2
stem conv2/bn2        3x3 stride-2 conv + BN + ReLU                      64 @ /4
layer1                4 Bottlenecks (expansion 4)                        256 @ /4
transition1           256 -> branches [18 @ /4, 36 @ /8]
stage2                1 module, 2 branches of 4 BasicBlocks              18, 36
transition2           a new branch from the /8 one                       + 72 @ /16
stage3                4 modules, 3 branches                              18, 36, 72
transition3           a new branch from the /16 one                      + 144 @ /32
stage4                3 modules, 4 branches                              18, 36, 72, 144
====================  =================================================  ==============

The module tree follows the HRNet classification code DiffNet builds on, so a DiffNet
``encoder.pth`` (and HRNet-W18's ImageNet checkpoint, less its classifier) loads by name:
``layer1.0.downsample.0.weight``, ``transition1.1.0.0.weight``,
``stage3.2.branches.1.3.conv2.weight``, ``stage4.0.fuse_layers.3.0.2.1.running_var`` ...
Like DiffNet, the encoder sees the image in [0, 1] without normalisation, and a lower branch
is brought up to a higher one by bilinear interpolation with aligned corners.

DiffNet's forward hands its decoder every stage's output, grouped by resolution (see
:class:`HRNetEncoder`); :func:`final_pyramid` keeps one feature per resolution for
decoders that take a plain pyramid.
"""

from __future__ import annotations

from typing import List, Sequence, Union

import torch
import torch.nn.functional as F
from torch import nn

from .resnet import BasicBlock, conv1x1, conv3x3, init_conv_bn, scale_channels

# Branch widths of HRNet-W18 at width 1, from highest to lowest resolution.
HRNET_W18_BRANCH_CHANNELS = (18, 36, 72, 144)
HRNET_STEM_CHANNELS = 64
STAGE1_BLOCKS = 4  # Bottlenecks in layer1
STAGE_MODULES = (1, 4, 3)  # HR modules in stages 2, 3, 4
BLOCKS_PER_BRANCH = 4

# DiffNet's feature list: [stem /2, [stem /4, stage2..4 at /4], [stage2..4 at /8], [stage3..4 at /16], /32]
HRNetFeatures = List[Union[torch.Tensor, List[torch.Tensor]]]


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


def conv_bn(in_channels: int, out_channels: int, stride: int, relu: bool) -> nn.Sequential:
    """3x3 conv + BN (+ ReLU): the unit of the transitions and of the downward fusions."""
    layers: List[nn.Module] = [conv3x3(in_channels, out_channels, stride), nn.BatchNorm2d(out_channels)]
    return nn.Sequential(*layers, nn.ReLU(inplace=True)) if relu else nn.Sequential(*layers)


def downward(in_channels: int, out_channels: int, halvings: int) -> nn.Sequential:
    """Bring a higher-resolution branch down by 2**halvings: one stride-2 conv per halving, the
    intermediate ones keeping the source's channels with a ReLU, the last one switching to
    out_channels without (the fused sum is rectified afterwards).
    x: [B,in_channels,H,W] -> [B,out_channels,H/2^halvings,W/2^halvings]"""
    steps = [conv_bn(in_channels, in_channels, 2, relu=True) for _ in range(halvings - 1)]
    return nn.Sequential(*steps, conv_bn(in_channels, out_channels, 2, relu=False))


class HighResolutionModule(nn.Module):
    """Parallel residual branches followed by all-to-all fusion.

    Branch ``i`` runs at stride ``4 * 2**i`` with ``channels[i]`` channels. fuse_layers[i][j]
    brings branch j to branch i: a 1x1 conv + BN then bilinear upsampling from a lower branch,
    :func:`downward` from a higher one, nothing for itself (an Identity, which holds no weights).
    forward(xs: list of [B,channels[i],H_i,W_i]) -> list of the same shapes, output i =
    ReLU(sum over j of branch j brought to branch i).
    """

    def __init__(self, channels: Sequence[int], blocks_per_branch: int) -> None:
        super().__init__()
        self.num_branches = len(channels)
        self.branches = nn.ModuleList(
            nn.Sequential(*[BasicBlock(c, c) for _ in range(blocks_per_branch)]) for c in channels)
        self.fuse_layers = nn.ModuleList(
            nn.ModuleList(nn.Identity() if source == target
                          else nn.Sequential(conv1x1(channels[source], channels[target]),
                                             nn.BatchNorm2d(channels[target])) if source > target
                          else downward(channels[source], channels[target], target - source)
                          for source in range(self.num_branches))
            for target in range(self.num_branches))
        self.relu = nn.ReLU(inplace=True)

    def forward(self, xs: List[torch.Tensor]) -> List[torch.Tensor]:
        if len(xs) != self.num_branches:
            raise ValueError(f"expected {self.num_branches} branch inputs, got {len(xs)}")
        branch_out = [branch(x) for branch, x in zip(self.branches, xs)]
        fused = []
        for target, row in enumerate(self.fuse_layers):
            total = None
            for source, bring in enumerate(row):  # summed in branch order, as HRNet does
                moved = bring(branch_out[source])
                if source > target:
                    moved = F.interpolate(moved, size=branch_out[target].shape[-2:], mode="bilinear",
                                          align_corners=True)
                total = moved if total is None else total + moved
            fused.append(self.relu(total))
        return fused


class Transition(nn.ModuleList):
    """Adapt the branch list between stages and spawn one new branch.

    Existing branches keep their resolution; a 3x3 conv + BN + ReLU is inserted only where the
    channel count changes (after stage 1), an Identity elsewhere. The new, lowest-resolution
    branch is a stride-2 one from the previous lowest, wrapped once more as HRNet names it
    (``transition1.1.0.0.weight``). A list itself, so that its entries are named 0, 1, ...
    forward(xs: list of len(in_channels)) -> list of len(out_channels)
    """

    def __init__(self, in_channels: Sequence[int], out_channels: Sequence[int]) -> None:
        if len(out_channels) != len(in_channels) + 1:
            raise ValueError("a transition adds exactly one branch")
        adapters: List[nn.Module] = [nn.Identity() if c_in == c_out else conv_bn(c_in, c_out, 1, relu=True)
                                     for c_in, c_out in zip(in_channels, out_channels)]
        super().__init__([*adapters, nn.Sequential(conv_bn(in_channels[-1], out_channels[-1], 2, relu=True))])

    def forward(self, xs: List[torch.Tensor]) -> List[torch.Tensor]:
        return [layer(x) for layer, x in zip(self, [*xs, xs[-1]])]


class HRNetEncoder(nn.Module):
    """HRNet-W18 as DiffNet uses it.

    Args:
        width: channel multiplier. Width 1 gives the exact W18 counts; other widths round the stem
            to a multiple of 8 and the branches to a multiple of 4 (at least 4), for small runs.
        num_input_channels: 3 for an image.

    forward(x: [B,3,H,W] in [0,1]) returns DiffNet's five entries:
        0: [B,64w,H/2,W/2]                       the first stem conv
        1: 4 tensors at /4: the second stem conv [B,64w,...] and branch 0 of stages 2, 3, 4 [B,18w,...]
        2: 3 tensors at /8: branch 1 of stages 2, 3, 4 [B,36w,...]
        3: 2 tensors at /16: branch 2 of stages 3, 4 [B,72w,...]
        4: [B,144w,H/32,W/32]                    branch 3 of stage 4
    ``num_ch_enc`` is [64w, 18w, 36w, 72w, 144w], as DiffNet's trainer sets it.
    """

    def __init__(self, width: float = 1.0, num_input_channels: int = 3) -> None:
        super().__init__()
        stem = scale_channels(HRNET_STEM_CHANNELS, width)
        branches = [scale_channels(c, width, divisor=4, minimum=4) for c in HRNET_W18_BRANCH_CHANNELS]
        self.num_ch_enc: List[int] = [stem] + branches

        self.conv1 = conv3x3(num_input_channels, stem, stride=2)
        self.bn1 = nn.BatchNorm2d(stem)
        self.conv2 = conv3x3(stem, stem, stride=2)
        self.bn2 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        # HRNet's layer1 has 64 planes whatever the stem: scaled like the stem here.
        stage1_out = stem * Bottleneck.expansion
        self.layer1 = nn.Sequential(Bottleneck(stem, stem),
                                    *[Bottleneck(stage1_out, stem) for _ in range(STAGE1_BLOCKS - 1)])
        self.transition1 = Transition([stage1_out], branches[:2])
        self.stage2 = _stage(branches[:2], STAGE_MODULES[0])
        self.transition2 = Transition(branches[:2], branches[:3])
        self.stage3 = _stage(branches[:3], STAGE_MODULES[1])
        self.transition3 = Transition(branches[:3], branches[:4])
        self.stage4 = _stage(branches[:4], STAGE_MODULES[2])
        init_conv_bn(self)

    def forward(self, x: torch.Tensor) -> HRNetFeatures:
        half = self.relu(self.bn1(self.conv1(x)))
        quarter = self.relu(self.bn2(self.conv2(half)))
        stage2 = self.stage2(self.transition1([self.layer1(quarter)]))
        stage3 = self.stage3(self.transition2(stage2))
        stage4 = self.stage4(self.transition3(stage3))
        return [half, [quarter, stage2[0], stage3[0], stage4[0]], [stage2[1], stage3[1], stage4[1]],
                [stage3[2], stage4[2]], stage4[3]]


def _stage(channels: Sequence[int], num_modules: int) -> nn.Sequential:
    """Chain num_modules HR modules; each passes a branch list on."""
    return nn.Sequential(*[HighResolutionModule(channels, BLOCKS_PER_BRANCH) for _ in range(num_modules)])


def final_pyramid(features: HRNetFeatures) -> List[torch.Tensor]:
    """One feature per resolution, the last stage's: [/2, /4, /8, /16, /32] with num_ch_enc channels."""
    return [f[-1] if isinstance(f, list) else f for f in features]
