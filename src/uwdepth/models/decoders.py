"""Depth decoders: Monodepth2's U-Net decoder and DiffNet's attention-fusion one.

Monodepth2's takes a 5-level encoder pyramid (strides /2 .. /32, channels ``num_ch_enc``),
DiffNet's the feature lists of HRNet (:mod:`uwdepth.models.hrnet`); both return sigmoid
disparities in a dict keyed ``("disp", s)`` with shape [B,1,H/2^s,W/2^s], where H, W is the
input image size. Scale 0 is full resolution.

The small building blocks (:class:`Conv3x3`, :class:`ConvBlock`,
:class:`SqueezeExcitation`, :func:`upsample`) live here and are shared by
both decoders.
"""

from __future__ import annotations

from typing import Dict, Iterable, List, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from .conv import Conv2d
from .resnet import scale_channels

# Decoder channels per output stride (/1, /2, /4, /8, /16) at width 1.
DECODER_BASE_CHANNELS = (16, 32, 64, 128, 256)

DispDict = Dict[Tuple[str, int], torch.Tensor]


def upsample(x: torch.Tensor) -> torch.Tensor:
    """Nearest-neighbour x2 upsampling. x: [B,C,H,W] -> [B,C,2H,2W]."""
    return F.interpolate(x, scale_factor=2, mode="nearest")


class Conv3x3(nn.Module):
    """3x3 convolution with reflection padding (keeps H, W).

    Reflection padding avoids the dark border artefacts zero padding causes in
    predicted disparity. Reflection is undefined for a 1-pixel-wide map (the
    /32 feature of a 32-pixel-high image), so such dimensions fall back to
    replicate padding, which is what reflection degenerates to there.

    The padding is applied functionally, so the only parameters are
    ``conv.weight``/``conv.bias`` as in Monodepth2's checkpoints.
    x: [B,in_channels,H,W] -> [B,out_channels,H,W]
    """

    def __init__(self, in_channels: int, out_channels: int, use_reflection: bool = True) -> None:
        super().__init__()
        self.use_reflection = use_reflection
        self.conv = Conv2d(int(in_channels), int(out_channels), kernel_size=3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.use_reflection:
            mode = "constant"
        elif x.shape[-1] > 1 and x.shape[-2] > 1:
            mode = "reflect"
        else:
            mode = "replicate"
        return self.conv(F.pad(x, (1, 1, 1, 1), mode=mode))


class ConvBlock(nn.Module):
    """Reflection-padded 3x3 conv followed by ELU.

    ELU rather than ReLU: Monodepth2 found it gives smoother disparities.
    x: [B,in_channels,H,W] -> [B,out_channels,H,W]
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nonlin(self.conv(x))


class SqueezeExcitation(nn.Module):
    """Channel attention: reweight channels by a gate computed from their means.

    global average pool -> Linear(c, max(c//16,1)) -> ReLU -> Linear -> sigmoid,
    then multiply the input channel-wise. In the fusion decoder this lets the
    network choose, per image, how much to trust the upsampled deep feature
    versus each skip feature.
    x: [B,C,H,W] -> [B,C,H,W]
    """

    def __init__(self, channels: int, reduction: int = 16) -> None:
        super().__init__()
        hidden = max(channels // reduction, 1)
        self.fc = nn.Sequential(
            nn.Linear(channels, hidden, bias=False),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, channels, bias=False),
            nn.Sigmoid(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = self.fc(x.mean(dim=(2, 3)))
        return x * gate[:, :, None, None]


def decoder_channels(width: float) -> List[int]:
    """Decoder channel counts for strides /1../16, scaled by ``width`` (min 8)."""
    return [scale_channels(c, width, divisor=8, minimum=8) for c in DECODER_BASE_CHANNELS]


def check_scales(scales: Iterable[int]) -> List[int]:
    """Validate and normalise the requested output scales (subset of 0..3)."""
    scale_list = sorted(set(int(s) for s in scales))
    if not scale_list or scale_list[0] < 0 or scale_list[-1] > 3:
        raise ValueError(f"scales must be a non-empty subset of 0..3, got {list(scales)}")
    return scale_list


def decoder_layout(num_ch_enc: Sequence[int], scales: Iterable[int], width: float):
    """Validated (encoder channels, output scales, decoder channels) shared by both decoders."""
    channels = [int(c) for c in num_ch_enc]
    if len(channels) != 5:
        raise ValueError(f"num_ch_enc must list 5 channel counts, got {channels}")
    return channels, check_scales(scales), decoder_channels(width)


def check_features(features: Sequence[torch.Tensor], num_ch_enc: Sequence[int]) -> None:
    """Fail early with a readable message if the pyramid does not match."""
    if len(features) != 5:
        raise ValueError(f"expected 5 encoder features, got {len(features)}")
    for level, (feat, channels) in enumerate(zip(features, num_ch_enc)):
        if feat.shape[1] != channels:
            raise ValueError(f"encoder feature {level} has {feat.shape[1]} channels, expected {channels}")


class Monodepth2Decoder(nn.Module):
    """Monodepth2's depth decoder (U-Net with skip connections).

    For level i = 4..0: ConvBlock, x2 upsample, concatenate encoder feature
    i-1 (when i > 0), ConvBlock. Level i then sits at stride 2^i; at each
    requested scale a Conv3x3 + sigmoid produces the disparity.

    Modules are kept in one ``nn.ModuleList`` named ``decoder`` in
    Monodepth2's order (upconv(4,0), upconv(4,1), ..., upconv(0,1), then one
    dispconv per scale) so that, at width 1 with all four scales,
    ``state_dict`` keys match its published ``depth.pth``.

    Args:
        num_ch_enc: channels of the 5 encoder features.
        scales: output scales, subset of 0..3.
        width: decoder channel multiplier.

    forward(features: 5 tensors [B,num_ch_enc[i],H/2^(i+1),W/2^(i+1)])
        -> {("disp", s): [B,1,H/2^s,W/2^s] in (0,1)}
    """

    def __init__(self, num_ch_enc: Sequence[int], scales: Iterable[int] = range(4), width: float = 1.0) -> None:
        super().__init__()
        self.num_ch_enc, self.scales, self.num_ch_dec = decoder_layout(num_ch_enc, scales, width)

        layers: List[nn.Module] = []
        for level in range(4, -1, -1):
            in_pre = self.num_ch_enc[-1] if level == 4 else self.num_ch_dec[level + 1]
            layers.append(ConvBlock(in_pre, self.num_ch_dec[level]))
            in_post = self.num_ch_dec[level] + (self.num_ch_enc[level - 1] if level > 0 else 0)
            layers.append(ConvBlock(in_post, self.num_ch_dec[level]))
        for scale in self.scales:
            layers.append(Conv3x3(self.num_ch_dec[scale], 1))
        self.decoder = nn.ModuleList(layers)
        self.sigmoid = nn.Sigmoid()

    def _upconv(self, level: int, step: int) -> nn.Module:
        """ConvBlock ``step`` (0 before upsampling, 1 after) of ``level``."""
        return self.decoder[2 * (4 - level) + step]

    def _dispconv(self, scale: int) -> nn.Module:
        return self.decoder[10 + self.scales.index(scale)]

    def forward(self, features: Sequence[torch.Tensor]) -> DispDict:
        check_features(features, self.num_ch_enc)
        outputs: DispDict = {}
        x = features[-1]
        for level in range(4, -1, -1):
            x = upsample(self._upconv(level, 0)(x))
            if level > 0:
                x = torch.cat([x, features[level - 1]], dim=1)
            x = self._upconv(level, 1)(x)
            if level in self.scales:
                outputs[("disp", level)] = self.sigmoid(self._dispconv(level)(x))
        return outputs


class AttentionModule(nn.Module):
    """DiffNet's fusion step: upsample the deeper feature, concatenate the shallower ones, weight
    the channels (:class:`SqueezeExcitation`), then a zero-padded 3x3 conv + ReLU. Named as
    DiffNet's ``Attention_Module`` (``ca.fc.0.weight``, ``conv_se.weight``).

    forward(deep: [B,deep_channels,h,w], skips: list of [B,c_k,2h,2w]) -> [B,out_channels,2h,2w]
    """

    def __init__(self, deep_channels: int, skip_channels: int, out_channels: int) -> None:
        super().__init__()
        fused_channels = deep_channels + skip_channels
        self.ca = SqueezeExcitation(fused_channels)
        self.conv_se = Conv2d(fused_channels, out_channels, kernel_size=3, padding=1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, deep: torch.Tensor, skips: Sequence[torch.Tensor]) -> torch.Tensor:
        fused = torch.cat([upsample(deep), *skips], dim=1)
        return self.relu(self.conv_se(self.ca(fused)))


class DiffNetDecoder(nn.Module):
    """DiffNet's depth decoder (``HRDepthDecoder``), on HRNet's feature lists.

    Steps (channels at width 1; ``e_i`` = ``num_ch_enc[i]``, features as
    :class:`~uwdepth.models.hrnet.HRNetEncoder` returns them):
        "72": /32 up + the two /16 features (2 e3)             -> 256 @ /16
        "36": 256 up + the three /8 features (3 e2)            -> 128 @ /8    disparity scale 3
        "18": 128 up + the four /4 features (3 e1 + e0)        -> 64 @ /4     disparity scale 2
        "9":  64 up + the /2 stem feature (e0)                 -> 32 @ /2     disparity scale 1
        "up_x9_0", upsample, "up_x9_1": ConvBlocks 32 -> 16 -> 16 @ /1     disparity scale 0
    ``convs`` is keyed as DiffNet's, and the same modules are listed again in ``decoder`` as
    DiffNet does, so its ``depth.pth`` (which holds both names for each weight) loads strictly
    and the files written here carry both names as DiffNet's do. All four disparity convolutions exist
    whatever ``scales`` asks for; forward returns the requested ones.

    forward(features) -> {("disp", s): [B,1,H/2^s,W/2^s] in (0,1)} for s in ``scales``.
    """

    def __init__(self, num_ch_enc: Sequence[int], scales: Iterable[int] = range(4), width: float = 1.0) -> None:
        super().__init__()
        self.num_ch_enc, self.scales, self.num_ch_dec = decoder_layout(num_ch_enc, scales, width)
        enc, dec = self.num_ch_enc, self.num_ch_dec
        self.convs = nn.ModuleDict()
        self.convs["up_x9_0"] = ConvBlock(dec[1], dec[0])
        self.convs["up_x9_1"] = ConvBlock(dec[0], dec[0])
        self.convs["72"] = AttentionModule(enc[4], 2 * enc[3], dec[4])
        self.convs["36"] = AttentionModule(dec[4], 3 * enc[2], dec[3])
        self.convs["18"] = AttentionModule(dec[3], 3 * enc[1] + enc[0], dec[2])
        self.convs["9"] = AttentionModule(dec[2], enc[0], dec[1])
        for s in range(4):
            self.convs[f"dispConvScale{s}"] = Conv3x3(dec[s], 1)
        self.decoder = nn.ModuleList(list(self.convs.values()))
        self.sigmoid = nn.Sigmoid()

    def forward(self, features: Sequence) -> DispDict:
        if len(features) != 5 or not all(isinstance(features[k], (list, tuple)) for k in (1, 2, 3)):
            raise ValueError("DiffNet's decoder takes HRNet's feature lists (model.encoder hrnet18)")
        x16 = self.convs["72"](features[4], features[3])
        x8 = self.convs["36"](x16, features[2])
        x4 = self.convs["18"](x8, features[1])
        x2 = self.convs["9"](x4, [features[0]])
        x1 = self.convs["up_x9_1"](upsample(self.convs["up_x9_0"](x2)))
        decoded = {0: x1, 1: x2, 2: x4, 3: x8}
        return {("disp", s): self.sigmoid(self.convs[f"dispConvScale{s}"](decoded[s])) for s in self.scales}
