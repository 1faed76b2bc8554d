"""UW-Net's networks (Gupta and Mitra, ICIP 2019): dense-block generators and patch discriminators.

UW-Net learns two mappings between unpaired domains with cycle consistency: underwater RGB ->
RGB-D (its fourth channel is the depth estimate) and RGB-D -> underwater RGB. Both generators
are fully convolutional DenseNets (FC-DenseNet: dense blocks on the way down and up, skip
connections between them) followed by a residual head, as in the authors' code; the
discriminators are PatchGAN-style stacks of stride-2 convolutions scoring overlapping patches.

Images are in [-1, 1] throughout (tanh outputs). The depth channel maps linearly onto
[0, max_depth] of the RGB-D set: -1 is at the camera, +1 is max_depth or farther.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class DenseLayer(nn.Module):
    """ReLU then a 3x3 convolution producing ``growth`` new channels (no normalisation, as the authors).
    x: [B,C,H,W] -> [B,growth,H,W]"""

    def __init__(self, in_channels: int, growth: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, growth, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(F.relu(x))


class DenseBlock(nn.Module):
    """``layers`` dense layers, each seeing the block input and every earlier layer's output.
    x: [B,C,H,W] -> the new features only, [B,layers*growth,H,W] (FC-DenseNet's up path keeps
    just these; the down path concatenates them to its input)."""

    def __init__(self, in_channels: int, layers: int, growth: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DenseLayer(in_channels + k * growth, growth) for k in range(layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        new = []
        for layer in self.layers:
            new.append(layer(torch.cat([x, *new], 1)))
        return torch.cat(new, 1)


class ResidualBlock(nn.Module):
    """Two reflection-padded 3x3 convolutions with instance norm, added to the input, then ReLU."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3)
        self.norm1 = nn.InstanceNorm2d(channels, affine=True)
        self.conv2 = nn.Conv2d(channels, channels, 3)
        self.norm2 = nn.InstanceNorm2d(channels, affine=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(F.pad(x, (1, 1, 1, 1), mode="reflect"))))
        y = self.norm2(self.conv2(F.pad(y, (1, 1, 1, 1), mode="reflect")))
        return F.relu(x + y)


class DenseGenerator(nn.Module):
    """FC-DenseNet generator: stem, ``blocks`` dense blocks down (each followed by a 1x1 conv and
    2x2 max-pool), a bottleneck block, ``blocks`` up (a stride-2 transposed conv, the skip
    concatenated, a dense block), then a 1x1 conv, residual blocks and a 3x3 conv with tanh.

    The authors' generator is blocks=5, layers=4, growth=12, stem=32, head=128, residual=3.
    forward(x: [B,in_channels,H,W] in [-1,1], H and W multiples of 2^blocks)
        -> [B,out_channels,H,W] in [-1,1]
    """

    def __init__(self, in_channels: int, out_channels: int, blocks: int = 5, layers: int = 4, growth: int = 12,
                 *, stem: int = 32, head: int = 128, residual: int = 3) -> None:
        super().__init__()
        self.blocks = blocks
        self.stem = nn.Sequential(nn.Conv2d(in_channels, stem, 7, padding=3), nn.InstanceNorm2d(stem, affine=True),
                                  nn.ReLU(inplace=True))
        channels, skips = stem, []
        self.down, self.pool = nn.ModuleList(), nn.ModuleList()
        for _ in range(blocks):
            self.down.append(DenseBlock(channels, layers, growth))
            channels += layers * growth
            skips.append(channels)
            self.pool.append(nn.Conv2d(channels, channels, 1))
        self.bottleneck = DenseBlock(channels, layers, growth)
        up_in = layers * growth
        self.up_conv, self.up = nn.ModuleList(), nn.ModuleList()
        for skip in reversed(skips):
            self.up_conv.append(nn.ConvTranspose2d(up_in, up_in, 3, stride=2, padding=1, output_padding=1))
            self.up.append(DenseBlock(up_in + skip, layers, growth))
            up_in = layers * growth
        last = 2 * up_in + skips[0]  # the top block's input (up-sampled + skip) and its new features
        self.head = nn.Sequential(nn.Conv2d(last, head, 1), nn.InstanceNorm2d(head, affine=True), nn.ReLU(inplace=True),
                                  *[ResidualBlock(head) for _ in range(residual)])
        self.out = nn.Conv2d(head, out_channels, 3, padding=1)
        for m in self.modules():  # the authors' N(0, 0.02) initialisation
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.normal_(m.weight, 0.0, 0.02)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        step = 2**self.blocks
        if x.shape[-1] % step or x.shape[-2] % step:
            raise ValueError(f"input height and width must be multiples of {step}, got {tuple(x.shape[-2:])}")
        x = self.stem(x)
        skips = []
        for block, pool in zip(self.down, self.pool):
            x = torch.cat([x, block(x)], 1)
            skips.append(x)
            x = F.max_pool2d(pool(F.relu(x)), 2)
        x = self.bottleneck(x)
        for up_conv, block, skip in zip(self.up_conv, self.up, reversed(skips)):
            joined = torch.cat([up_conv(x), skip], 1)
            x = block(joined)
        x = self.head(torch.cat([x, joined], 1))
        return torch.tanh(self.out(x))


class PatchDiscriminator(nn.Module):
    """PatchGAN: four 4x4 stride-2 convolutions (instance norm, LeakyReLU 0.2) and a 4x4
    stride-1 convolution to one score per overlapping patch.
    forward(x: [B,in_channels,H,W]) -> [B,1,h,w] raw scores (LSGAN compares them with 0 and 1)."""

    def __init__(self, in_channels: int, base: int = 64) -> None:
        super().__init__()
        layers, channels = [], in_channels
        for k in range(4):
            out = base * 2**k
            layers += [nn.Conv2d(channels, out, 4, stride=2, padding=1), nn.InstanceNorm2d(out, affine=True),
                       nn.LeakyReLU(0.2, inplace=True)]
            channels = out
        layers.append(nn.Conv2d(channels, 1, 4, stride=1, padding=1))
        self.net = nn.Sequential(*layers)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.normal_(m.weight, 0.0, 0.02)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class UWNet(nn.Module):
    """The four networks: to_rgbd (underwater RGB -> RGB-D), to_water (RGB-D -> underwater RGB),
    and a discriminator per domain."""

    def __init__(self, blocks: int = 5, layers: int = 4, growth: int = 12, stem: int = 32, head: int = 128,
                 *, residual: int = 3, disc_base: int = 64) -> None:
        super().__init__()
        kwargs = dict(blocks=blocks, layers=layers, growth=growth, stem=stem, head=head, residual=residual)
        self.to_rgbd = DenseGenerator(3, 4, **kwargs)
        self.to_water = DenseGenerator(4, 3, **kwargs)
        self.judge_rgbd = PatchDiscriminator(4, disc_base)
        self.judge_water = PatchDiscriminator(3, disc_base)


def depth_from_channel(channel: torch.Tensor, max_depth: float) -> torch.Tensor:
    """UW-Net's depth readout: the fourth channel in [-1, 1] mapped linearly to [0, max_depth]."""
    return (channel.clamp(-1, 1) + 1) * 0.5 * max_depth


def channel_from_depth(depth: torch.Tensor, max_depth: float) -> torch.Tensor:
    """The RGB-D set's depth as the fourth channel: [0, max_depth] -> [-1, 1]; no depth (0) and
    anything beyond max_depth count as far (+1)."""
    far = (depth <= 0) | (depth >= max_depth)
    return torch.where(far, torch.ones_like(depth), depth / max_depth * 2 - 1)
