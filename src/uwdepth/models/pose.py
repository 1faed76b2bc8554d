"""Monodepth2's pose decoder: relative camera motion from encoder features."""

from __future__ import annotations

from typing import List, Sequence, Tuple, Union

import torch
from torch import nn

from .conv import Conv2d
from .resnet import scale_channels

# Hidden channels of the pose head at width 1.
POSE_BASE_CHANNELS = 256

# Monodepth2 shrinks the raw output so that the initial pose is close to the
# identity transform; large random initial motions make the photometric loss
# uninformative early in training.
POSE_OUTPUT_SCALE = 0.01

FeaturePyramid = Sequence[torch.Tensor]


class PoseDecoder(nn.Module):
    """Regress axis-angle rotation and translation from the deepest feature.

    Layers, in this order inside ``nn.ModuleList`` ``net`` (so that
    ``state_dict`` keys ``net.0.weight`` .. ``net.3.bias`` match Monodepth2's
    ``pose.pth`` at width 1):
        net[0] ("squeeze",): 1x1 conv, num_ch_enc[-1] -> 256, then ReLU
        net[1] ("pose", 0):  3x3 conv, num_input_features*256 -> 256, ReLU
        net[2] ("pose", 1):  3x3 conv, 256 -> 256, ReLU
        net[3] ("pose", 2):  1x1 conv, 256 -> 6*num_frames_to_predict_for
    followed by a spatial mean and the 0.01 output scaling.

    Args:
        num_ch_enc: channels of the encoder pyramid (only the last is used).
        num_input_features: how many encoder pyramids are concatenated (1 when
            a single encoder sees the stacked frame pair).
        num_frames_to_predict_for: number of relative poses to output.
        width: multiplier for the 256 hidden channels (multiple of 8, min 8).

    forward(input_features): either one pyramid (list of 5 tensors, last one
    [B,num_ch_enc[-1],h,w]) or a list of ``num_input_features`` pyramids.
    Returns (axisangle, translation), each [B,num_frames_to_predict_for,1,3].
    """

    def __init__(
        self,
        num_ch_enc: Sequence[int],
        num_input_features: int = 1,
        num_frames_to_predict_for: int = 1,
        width: float = 1.0,
    ) -> None:
        super().__init__()
        if num_input_features < 1 or num_frames_to_predict_for < 1:
            raise ValueError("num_input_features and num_frames_to_predict_for must be >= 1")
        self.num_ch_enc = [int(c) for c in num_ch_enc]
        self.num_input_features = num_input_features
        self.num_frames_to_predict_for = num_frames_to_predict_for
        hidden = scale_channels(POSE_BASE_CHANNELS, width, divisor=8, minimum=8)
        self.hidden_channels = hidden
        self.net = nn.ModuleList(
            [
                Conv2d(self.num_ch_enc[-1], hidden, kernel_size=1),
                Conv2d(num_input_features * hidden, hidden, kernel_size=3, padding=1),
                Conv2d(hidden, hidden, kernel_size=3, padding=1),
                Conv2d(hidden, 6 * num_frames_to_predict_for, kernel_size=1),
            ]
        )
        self.relu = nn.ReLU()

    def _as_pyramid_list(self, input_features: Union[FeaturePyramid, Sequence[FeaturePyramid]]) -> List[FeaturePyramid]:
        """Accept a bare pyramid as shorthand for a one-element list of them."""
        if len(input_features) > 0 and isinstance(input_features[0], torch.Tensor):
            pyramids = [input_features]
        else:
            pyramids = list(input_features)
        if len(pyramids) != self.num_input_features:
            raise ValueError(f"expected {self.num_input_features} feature pyramid(s), got {len(pyramids)}")
        return pyramids

    def forward(
        self, input_features: Union[FeaturePyramid, Sequence[FeaturePyramid]]
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        squeeze, *pose_convs = self.net
        deepest = [pyramid[-1] for pyramid in self._as_pyramid_list(input_features)]
        out = torch.cat([self.relu(squeeze(feat)) for feat in deepest], dim=1)
        for index, conv in enumerate(pose_convs):
            out = conv(out)
            if index < len(pose_convs) - 1:
                out = self.relu(out)
        # Averaging over space makes the head independent of image size.
        out = POSE_OUTPUT_SCALE * out.mean(dim=(2, 3)).view(-1, self.num_frames_to_predict_for, 1, 6)
        axisangle = out[..., :3]
        translation = out[..., 3:]
        return axisangle, translation
