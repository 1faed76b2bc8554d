"""The original Monodepth2 training step, for timing side by side with uwdepth's.

The registry's ``monodepth2`` package carries Monodepth2's own ``trainer.py``, ``layers.py`` and
``networks``. They import torchvision's ResNet (whose wheels do not load with this torch),
tensorboardX, IPython and KITTI datasets; the stand-ins here supply only what the networks and
``Trainer.process_batch`` touch. The trainer is assembled without its ``__init__`` (which opens
KITTI and log folders) but with the same networks, SSIM, back-projection and options a
``--pose_model_type separate_resnet`` monocular run builds.
"""

from __future__ import annotations

import contextlib
import sys
import types
from collections.abc import Callable, Iterator

import torch
from torch import nn

MONODEPTH2_MODULES = ("trainer", "networks", "layers", "utils", "kitti_utils")


def torchvision_stand_in() -> types.ModuleType:
    """The few pieces of torchvision.models Monodepth2's encoders use: torchvision's ResNet layout
    (conv1, bn1, relu, maxpool, layer1-4 of BasicBlocks, avgpool, fc)."""

    class BasicBlock(nn.Module):
        expansion = 1

        def __init__(self, inplanes, planes, stride=1, downsample=None):
            super().__init__()
            self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.relu = nn.ReLU(inplace=True)
            self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
            self.bn2 = nn.BatchNorm2d(planes)
            self.downsample = downsample

        def forward(self, x):
            identity = x if self.downsample is None else self.downsample(x)
            out = self.relu(self.bn1(self.conv1(x)))
            return self.relu(self.bn2(self.conv2(out)) + identity)

    class Bottleneck(nn.Module):  # named by Monodepth2's ResNet-50 branch, never built here
        expansion = 4

    class ResNet(nn.Module):
        def __init__(self, block, layers, num_classes=1000):
            super().__init__()
            self.inplanes = 64
            self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            self.relu = nn.ReLU(inplace=True)
            self.maxpool = nn.MaxPool2d(3, 2, 1)
            self.layer1 = self._make_layer(block, 64, layers[0])
            self.layer2 = self._make_layer(block, 128, layers[1], stride=2)
            self.layer3 = self._make_layer(block, 256, layers[2], stride=2)
            self.layer4 = self._make_layer(block, 512, layers[3], stride=2)
            self.avgpool = nn.AdaptiveAvgPool2d(1)
            self.fc = nn.Linear(512 * block.expansion, num_classes)

        def _make_layer(self, block, planes, blocks, stride=1):
            downsample = None
            if stride != 1 or self.inplanes != planes * block.expansion:
                downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes * block.expansion, 1, stride, bias=False),
                                           nn.BatchNorm2d(planes * block.expansion))
            layers = [block(self.inplanes, planes, stride, downsample)]
            self.inplanes = planes * block.expansion
            layers += [block(self.inplanes, planes) for _ in range(1, blocks)]
            return nn.Sequential(*layers)

    resnet = types.ModuleType("torchvision.models.resnet")
    resnet.BasicBlock, resnet.Bottleneck, resnet.ResNet, resnet.model_urls = BasicBlock, Bottleneck, ResNet, {}
    models = types.ModuleType("torchvision.models")
    models.resnet, models.ResNet = resnet, ResNet
    models.resnet18 = lambda pretrained=False: ResNet(BasicBlock, [2, 2, 2, 2])
    models.resnet34 = lambda pretrained=False: ResNet(BasicBlock, [3, 4, 6, 3])
    models.resnet50 = models.resnet101 = models.resnet152 = None
    vision = types.ModuleType("torchvision")
    vision.models = models
    return vision


def stand_in_modules() -> dict[str, types.ModuleType]:
    """Everything Monodepth2's trainer imports that this environment lacks, by module name."""
    vision = torchvision_stand_in()
    tensorboard = types.ModuleType("tensorboardX")
    tensorboard.SummaryWriter = object
    ipython = types.ModuleType("IPython")
    ipython.embed = lambda *a, **k: None
    return {"torchvision": vision, "torchvision.models": vision.models, "torchvision.models.resnet": vision.models.resnet,
            "tensorboardX": tensorboard, "IPython": ipython, "datasets": types.ModuleType("datasets")}


@contextlib.contextmanager
def monodepth2_imports() -> Iterator[types.ModuleType]:
    """Import Monodepth2's ``trainer`` over the stand-ins; sys.modules is restored on exit.
    Raises ImportError when the package is not installed."""
    added = stand_in_modules()
    saved = {name: sys.modules.get(name) for name in [*added, *MONODEPTH2_MODULES]}
    try:
        sys.modules.update(added)
        for name in MONODEPTH2_MODULES:
            sys.modules.pop(name, None)
        import trainer  # the registry's monodepth2 package

        yield trainer
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module


def monodepth2_step(trainer_module: types.ModuleType, frames: torch.Tensor, K: torch.Tensor,
                    seed: int = 0) -> Callable[[], float]:
    """A callable running Monodepth2's ``Trainer.process_batch`` and the backward pass on one batch,
    returning the loss. frames: [B,3,3,H,W] in [0,1], frame ids (0, -1, 1); K: [B,4,4] at full size.
    Full-width ResNet-18 depth and separate pose networks, Monodepth2's defaults otherwise."""
    import layers
    import networks

    B, _, _, H, W = frames.shape
    opt = types.SimpleNamespace(scales=[0, 1, 2, 3], frame_ids=[0, -1, 1], height=H, width=W, batch_size=B,
                                min_depth=0.1, max_depth=100.0, pose_model_type="separate_resnet",
                                pose_model_input="pairs", v1_multiscale=False, disable_automasking=False,
                                avg_reprojection=False, predictive_mask=False, no_ssim=False,
                                disparity_smoothness=1e-3, use_stereo=False)
    torch.manual_seed(seed)
    t = trainer_module.Trainer.__new__(trainer_module.Trainer)
    t.opt, t.device = opt, torch.device("cpu")
    t.num_scales, t.num_input_frames, t.num_pose_frames, t.use_pose_net = 4, 3, 2, True
    encoder = networks.ResnetEncoder(18, False)
    pose_encoder = networks.ResnetEncoder(18, False, num_input_images=2)
    t.models = {"encoder": encoder, "depth": networks.DepthDecoder(encoder.num_ch_enc, opt.scales),
                "pose_encoder": pose_encoder,
                "pose": networks.PoseDecoder(pose_encoder.num_ch_enc, num_input_features=1, num_frames_to_predict_for=2)}
    t.ssim = layers.SSIM()
    t.backproject_depth = {0: layers.BackprojectDepth(B, H, W)}
    t.project_3d = {0: layers.Project3D(B, H, W)}
    params = [p for m in t.models.values() for p in m.parameters()]
    inputs = {("K", 0): K, ("inv_K", 0): torch.linalg.inv(K)}
    for j, fid in enumerate(opt.frame_ids):
        inputs[("color_aug", fid, 0)] = frames[:, j]
        for s in opt.scales:
            size = (H // 2**s, W // 2**s)
            inputs[("color", fid, s)] = frames[:, j] if s == 0 else nn.functional.interpolate(frames[:, j], size, mode="area")

    def step() -> float:
        cuda = torch.Tensor.cuda
        torch.Tensor.cuda = lambda self, *a, **k: self  # compute_losses moves its tie-break noise with .cuda()
        try:
            _, losses = t.process_batch(dict(inputs))
        finally:
            torch.Tensor.cuda = cuda
        losses["loss"].backward()
        for p in params:
            p.grad = None
        return float(losses["loss"])

    return step
