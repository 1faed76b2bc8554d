"""Hand-written ResNet-18/34 encoder in the Monodepth2 layout.

The module tree mirrors torchvision's ResNet (``conv1``, ``bn1``, ``relu``,
``maxpool``, ``layer1`` .. ``layer4``) nested under an attribute called
``encoder``, so at ``width=1`` the ``state_dict`` keys are identical to the
ones in Monodepth2's published ``encoder.pth`` / ``pose_encoder.pth`` files
(e.g. ``encoder.layer2.0.downsample.0.weight``) and those weights load with a
plain ``load_state_dict``.

The classification head (avgpool + fc) is deliberately absent: depth and pose
only need the multi-scale feature maps.
"""

from __future__ import annotations

from typing import List, Sequence

import torch
from torch import nn

from .batchnorm import SplitBatchNorm2d
from .conv import Conv2d

# Monodepth2 normalises with a single scalar mean/std for all channels rather
# than the per-channel ImageNet statistics; matching it keeps published
# weights usable.
IMAGE_MEAN = 0.45
IMAGE_STD = 0.225

# Number of BasicBlocks in each of the four residual stages.
RESNET_STAGE_BLOCKS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}

# Output channels of the stem and the four stages at width 1.
RESNET_BASE_CHANNELS = (64, 64, 128, 256, 512)


def scale_channels(channels: int, width: float, divisor: int = 8, minimum: int = 8) -> int:
    """Scale a channel count by ``width`` for slimmer or wider networks.

    At ``width == 1`` the count is returned unchanged, so the reference
    architectures (including HRNet's 18-channel branch, which is not a
    multiple of 4 or 8) are reproduced exactly. Any other width is rounded to
    the nearest multiple of ``divisor`` and clamped to at least ``minimum``,
    which keeps convolutions reasonably shaped for tiny test networks.

    Args:
        channels: channel count of the reference (width 1) architecture.
        width: multiplier, must be positive.
        divisor: rounding granularity used when ``width != 1``.
        minimum: smallest channel count returned.
    """
    if width <= 0:
        raise ValueError(f"width must be positive, got {width}")
    if width == 1.0:
        return int(channels)
    scaled = channels * width
    rounded = int(scaled + divisor / 2) // divisor * divisor
    return max(minimum, rounded)


def normalize_image(img: torch.Tensor) -> torch.Tensor:
    """Map an image from [0,1] to the range the encoders were trained on.

    img: [B,C,H,W] in [0,1] (C may be 6 for a stacked frame pair).
    Returns [B,C,H,W], roughly zero-mean and unit-variance.
    """
    return (img - IMAGE_MEAN) / IMAGE_STD


def init_conv_bn(module: nn.Module) -> None:
    """Kaiming-normal init for convolutions, identity init for BatchNorm.

    ``fan_out`` with a ReLU gain is what torchvision uses for ResNets; it keeps
    activation variance stable through the residual stack at initialisation.
    """
    for layer in module.modules():
        if isinstance(layer, nn.Conv2d):
            nn.init.kaiming_normal_(layer.weight, mode="fan_out", nonlinearity="relu")
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
        elif isinstance(layer, nn.BatchNorm2d):
            nn.init.ones_(layer.weight)
            nn.init.zeros_(layer.bias)


def conv3x3(in_channels: int, out_channels: int, stride: int = 1) -> nn.Conv2d:
    """Bias-free 3x3 convolution with zero padding, as in ResNet."""
    return Conv2d(in_channels, out_channels, kernel_size=3, stride=stride, padding=1, bias=False)


def conv1x1(in_channels: int, out_channels: int, stride: int = 1) -> nn.Conv2d:
    """Bias-free 1x1 convolution, used for projections and shortcuts."""
    return Conv2d(in_channels, out_channels, kernel_size=1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 conv+BN layers with an identity (or projected) shortcut.

    x: [B,in_channels,H,W] -> [B,channels,H/stride,W/stride]
    """

    expansion = 1

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = conv3x3(in_channels, channels, stride)
        self.bn1 = SplitBatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(channels, channels)
        self.bn2 = SplitBatchNorm2d(channels)
        # The shortcut only needs a projection when the shape changes; keeping
        # it absent otherwise matches torchvision's parameter names and count.
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                conv1x1(in_channels, channels, stride),
                SplitBatchNorm2d(channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + shortcut)


def make_stage(in_channels: int, channels: int, num_blocks: int, stride: int) -> nn.Sequential:
    """Stack ``num_blocks`` BasicBlocks; only the first one may downsample."""
    blocks = [BasicBlock(in_channels, channels, stride)]
    blocks += [BasicBlock(channels, channels) for _ in range(num_blocks - 1)]
    return nn.Sequential(*blocks)


class ResNetBackbone(nn.Module):
    """torchvision-compatible ResNet trunk without the classification head.

    The attribute names are the torchvision ones on purpose (see module
    docstring). ``forward`` is not used; :class:`ResnetEncoder` walks the
    layers itself to collect the intermediate features.
    """

    def __init__(self, stage_blocks: Sequence[int], channels: Sequence[int], num_input_channels: int) -> None:
        super().__init__()
        stem_channels = channels[0]
        self.conv1 = Conv2d(num_input_channels, stem_channels, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = SplitBatchNorm2d(stem_channels)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = make_stage(stem_channels, channels[1], stage_blocks[0], stride=1)
        self.layer2 = make_stage(channels[1], channels[2], stage_blocks[1], stride=2)
        self.layer3 = make_stage(channels[2], channels[3], stage_blocks[2], stride=2)
        self.layer4 = make_stage(channels[3], channels[4], stage_blocks[3], stride=2)


class ResnetEncoder(nn.Module):
    """ResNet-18/34 feature pyramid encoder (Monodepth2's ``ResnetEncoder``).

    Args:
        num_layers: 18 or 34.
        num_input_channels: 3 for a single image, 6 for a stacked frame pair
            (the pose network).
        width: channel multiplier; ``num_ch_enc`` reports the result.

    forward(x: [B,C,H,W] in [0,1]) returns 5 features:
        0: [B,c0,H/2,W/2]   stem conv output (after BN+ReLU)
        1: [B,c1,H/4,W/4]   layer1 (after the max-pool)
        2: [B,c2,H/8,W/8]   layer2
        3: [B,c3,H/16,W/16] layer3
        4: [B,c4,H/32,W/32] layer4
    with (c0..c4) = ``num_ch_enc`` = (64, 64, 128, 256, 512) at width 1.
    """

    def __init__(self, num_layers: int = 18, num_input_channels: int = 3, width: float = 1.0) -> None:
        super().__init__()
        if num_layers not in RESNET_STAGE_BLOCKS:
            raise ValueError(f"num_layers must be one of {sorted(RESNET_STAGE_BLOCKS)}, got {num_layers}")
        if num_input_channels < 1:
            raise ValueError(f"num_input_channels must be >= 1, got {num_input_channels}")
        self.num_layers = num_layers
        self.num_input_channels = num_input_channels
        self.num_ch_enc: List[int] = [scale_channels(c, width) for c in RESNET_BASE_CHANNELS]
        self.encoder = ResNetBackbone(RESNET_STAGE_BLOCKS[num_layers], self.num_ch_enc, num_input_channels)
        init_conv_bn(self)

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        trunk = self.encoder
        features = [trunk.relu(trunk.bn1(trunk.conv1(normalize_image(x))))]
        features.append(trunk.layer1(trunk.maxpool(features[-1])))
        features.append(trunk.layer2(features[-1]))
        features.append(trunk.layer3(features[-1]))
        features.append(trunk.layer4(features[-1]))
        return features
