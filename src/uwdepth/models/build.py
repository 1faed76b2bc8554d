"""The networks a run trains, built from the validated model config, and what model.json records."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uwdepth.config import ModelConfig
from uwdepth.models.imagenet import load_imagenet
from uwdepth.models.nets import DepthNet, PoseNet

SCALES = (0, 1, 2, 3)  # Monodepth2's four disparity scales


@dataclass
class Networks:
    depth: DepthNet
    pose: PoseNet


def build_networks(model: ModelConfig) -> Networks:
    return Networks(DepthNet(model.encoder, model.decoder, width=model.width, scales=SCALES),
                    PoseNet(18, width=model.pose_width))


def imagenet_start(nets: Networks, model: ModelConfig) -> dict:
    """Load model.pretrained into the depth encoder and model.pose_pretrained (or, with a ResNet
    depth encoder, model.pretrained) into the pose encoder. Returns what was loaded, for the
    run's summary: {"depth": file, "pose": file, "unused": the files' keys left out}."""
    loaded, unused = {}, []
    resnet_prefix = "encoder."  # the ResNet encoders hold torchvision's tree under .encoder
    if model.pretrained:
        prefix = resnet_prefix if model.encoder.startswith("resnet") else ""
        unused += load_imagenet(nets.depth.encoder, Path(model.pretrained), prefix)
        loaded["depth"] = model.pretrained
    pose_file = model.pose_pretrained or (model.pretrained if model.encoder == "resnet18" else None)
    if pose_file:
        unused += load_imagenet(nets.pose.encoder, Path(pose_file), resnet_prefix, frames=2)
        loaded["pose"] = pose_file
    return {**loaded, "unused": len(set(unused))} if loaded else {}


def model_info(model: ModelConfig, height: int, width: int, intrinsics: dict | None = None) -> dict:
    """What model.json records so a trained folder can be rebuilt without params.yaml."""
    return {"encoder": model.encoder, "decoder": model.decoder, "model_width": model.width,
            "pose_width": model.pose_width, "min_depth": model.min_depth, "max_depth": model.max_depth,
            "height": height, "width": width, "intrinsics": intrinsics}
