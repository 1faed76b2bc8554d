"""Complete depth and pose networks plus small helpers around them."""

from __future__ import annotations

from typing import Iterable, Tuple, TypeVar

import torch
from torch import nn

from .batchnorm import split_batches
from .decoders import DiffNetDecoder, DispDict, Monodepth2Decoder
from .hrnet import HRNetEncoder, final_pyramid
from .pose import PoseDecoder
from .resnet import ResnetEncoder

# The encoders downsample by 32 and the decoders upsample back by exact
# factors of 2, so other sizes would produce misaligned skip connections.
SIZE_MULTIPLE = 32

ENCODER_NAMES = ("resnet18", "resnet34", "hrnet18")
DECODER_NAMES = {"monodepth2": Monodepth2Decoder, "diffnet": DiffNetDecoder}

Number = TypeVar("Number", float, torch.Tensor)


def build_encoder(name: str, width: float = 1.0, num_input_channels: int = 3) -> nn.Module:
    """Construct an encoder by name ("resnet18", "resnet34" or "hrnet18")."""
    if name == "resnet18":
        return ResnetEncoder(18, num_input_channels=num_input_channels, width=width)
    if name == "resnet34":
        return ResnetEncoder(34, num_input_channels=num_input_channels, width=width)
    if name == "hrnet18":
        return HRNetEncoder(width=width, num_input_channels=num_input_channels)
    raise ValueError(f"unknown encoder {name!r}; choose one of {', '.join(ENCODER_NAMES)}")


def check_image_size(img: torch.Tensor, what: str = "input") -> None:
    """Raise ValueError unless ``img`` is [B,C,H,W] with H, W multiples of 32."""
    if img.dim() != 4:
        raise ValueError(f"{what} must be a 4-D tensor [B,C,H,W], got shape {tuple(img.shape)}")
    height, width = img.shape[-2:]
    if height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
        raise ValueError(
            f"{what} height and width must be multiples of {SIZE_MULTIPLE}, got {height}x{width}; "
            f"resize or crop to e.g. {max(SIZE_MULTIPLE, height // SIZE_MULTIPLE * SIZE_MULTIPLE)}x"
            f"{max(SIZE_MULTIPLE, width // SIZE_MULTIPLE * SIZE_MULTIPLE)}"
        )


class DepthNet(nn.Module):
    """Monocular depth network: encoder pyramid + disparity decoder.

    Args:
        encoder: "resnet18", "resnet34" or "hrnet18".
        decoder: "monodepth2" or "diffnet".
        width: channel multiplier applied to both encoder and decoder.
        scales: disparity scales to output, subset of 0..3.

    forward(img: [B,3,H,W] in [0,1], H and W multiples of 32)
        -> {("disp", s): [B,1,H/2^s,W/2^s] in (0,1)} for s in ``scales``.
    """

    def __init__(
        self,
        encoder: str = "resnet18",
        decoder: str = "monodepth2",
        width: float = 1.0,
        scales: Iterable[int] = (0, 1, 2, 3),
    ) -> None:
        super().__init__()
        if decoder not in DECODER_NAMES:
            raise ValueError(f"unknown decoder {decoder!r}; choose one of {', '.join(DECODER_NAMES)}")
        self.encoder_name = encoder
        self.decoder_name = decoder
        self.width = width
        self.scales = tuple(sorted(set(int(s) for s in scales)))
        if decoder == "diffnet" and encoder != "hrnet18":
            raise ValueError(f"the diffnet decoder takes HRNet's feature lists: use encoder hrnet18, not {encoder}")
        self.encoder = build_encoder(encoder, width=width)
        self.decoder = DECODER_NAMES[decoder](self.encoder.num_ch_enc, scales=self.scales, width=width)
        # Monodepth2's decoder takes one feature per resolution: HRNet's last stage's.
        self.plain_pyramid = encoder == "hrnet18" and decoder != "diffnet"

    def forward(self, img: torch.Tensor) -> DispDict:
        check_image_size(img, "image")
        features = self.encoder(img)
        return self.decoder(final_pyramid(features) if self.plain_pyramid else features)


class PoseNet(nn.Module):
    """Relative pose between two frames from a separate ResNet encoder.

    The two RGB frames are stacked along channels, so the encoder's first
    convolution takes 6 channels; everything else is a normal ResNet.

    Args:
        num_layers: 18 or 34.
        width: channel multiplier for encoder and pose head.

    The head predicts two transforms and the first is used, as Monodepth2's "separate_resnet"
    pose network does, so its published pose.pth loads as it is.

    forward(pair: [pairs*B,6,H,W] in [0,1], H and W multiples of 32, pairs: int = 1)
        -> (axisangle [pairs*B,1,1,3], translation [pairs*B,1,1,3])
    ``pairs`` batches of B frame pairs stacked in one call (one batch per source frame) each keep
    their own batch-norm statistics, so the call equals ``pairs`` calls of B up to rounding, and
    runs faster: fewer, larger convolutions (reports/bench.md).
    """

    def __init__(self, num_layers: int = 18, width: float = 1.0) -> None:
        super().__init__()
        self.encoder = ResnetEncoder(num_layers, num_input_channels=6, width=width)
        self.decoder = PoseDecoder(
            self.encoder.num_ch_enc, num_input_features=1, num_frames_to_predict_for=2, width=width
        )

    def forward(self, pair: torch.Tensor, pairs: int = 1) -> Tuple[torch.Tensor, torch.Tensor]:
        check_image_size(pair, "frame pair")
        if pair.shape[1] != 6:
            raise ValueError(f"frame pair must have 6 channels (two RGB frames), got {pair.shape[1]}")
        if pairs < 1 or pair.shape[0] % pairs:
            raise ValueError(f"a batch of {pair.shape[0]} frame pairs does not split into {pairs} equal batches")
        with split_batches(self.encoder, pairs):
            features = self.encoder(pair)
        axisangle, translation = self.decoder([features])
        return axisangle[:, :1], translation[:, :1]


def disp_to_depth(disp: Number, min_depth: float, max_depth: float) -> Tuple[Number, Number]:
    """Convert sigmoid disparity to depth within [min_depth, max_depth].

    The sigmoid output is mapped linearly onto inverse depth, so disp 0 gives
    ``max_depth`` and disp 1 gives ``min_depth``.
    disp: tensor (any shape) or float in [0,1].
    Returns (scaled_disp, depth) with the same shape as ``disp``.
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    depth = 1.0 / scaled_disp
    return scaled_disp, depth


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    """Total number of parameter elements (optionally only trainable ones)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)

