"""Depth and pose networks (ResNet / HRNet encoders, Monodepth2 / DiffNet decoders)."""

from .hrnet import HRNetEncoder
from .nets import DepthNet, PoseNet, count_parameters, disp_to_depth
from .resnet import ResnetEncoder

__all__ = [
    "DepthNet",
    "PoseNet",
    "disp_to_depth",
    "count_parameters",
    "ResnetEncoder",
    "HRNetEncoder",
]
