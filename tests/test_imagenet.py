"""ImageNet starts from local files written in torchvision's ResNet-18 and HRNet-W18's layouts, and
the pretrain stage's refusal to pretrain on nothing."""

import pytest
import torch

from uwdepth.config import ModelConfig
from uwdepth.errors import ConfigError, UwdepthError
from uwdepth.method.train import RunConfig, _Optimisation
from uwdepth.models.build import build_networks, imagenet_start
from uwdepth.models.hrnet import HRNetEncoder
from uwdepth.models.resnet import ResnetEncoder


def _randomised(module, seed):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for tensor in module.state_dict().values():
            if tensor.is_floating_point():
                tensor.copy_(torch.rand(tensor.shape, generator=gen) + 0.5)
    return module


def _torchvision_resnet18(path, seed=1):
    """A file laid out as torchvision's resnet18-*.pth: no "encoder." level, the fc head, and no
    batch-norm counters (older checkpoints have none)."""
    own = _randomised(ResnetEncoder(18, width=1.0), seed).state_dict()
    state = {k[len("encoder."):]: v for k, v in own.items() if not k.endswith("num_batches_tracked")}
    state.update({"fc.weight": torch.zeros(1000, 512), "fc.bias": torch.zeros(1000)})
    torch.save(state, path)
    return state


def _hrnet_w18_imagenet(path, seed=2):
    """A file laid out as HRNet-W18's ImageNet checkpoint: the encoder's names plus its classifier."""
    state = dict(_randomised(HRNetEncoder(width=1.0), seed).state_dict())
    state.update({"incre_modules.0.0.conv1.weight": torch.zeros(32, 18, 1, 1), "classifier.weight": torch.zeros(1000, 2048)})
    torch.save(state, path)
    return state


def test_torchvision_resnet18_starts_the_depth_and_pose_encoders(tmp_path):
    file = tmp_path / "resnet18-f37072fd.pth"
    state = _torchvision_resnet18(file)
    nets = build_networks(ModelConfig(width=1.0, pose_width=1.0, pretrained=str(file)))
    loaded = imagenet_start(nets, ModelConfig(width=1.0, pose_width=1.0, pretrained=str(file)))
    assert loaded == {"depth": str(file), "pose": str(file), "unused": 2}
    depth, pose = nets.depth.encoder.state_dict(), nets.pose.encoder.state_dict()
    assert all(torch.equal(depth["encoder." + k], v) for k, v in state.items() if not k.startswith("fc."))
    # two stacked frames: conv1 repeated along its inputs and halved, as Monodepth2 does
    assert torch.equal(pose["encoder.conv1.weight"], torch.cat([state["conv1.weight"]] * 2, 1) / 2)
    assert torch.equal(pose["encoder.layer4.1.bn2.running_var"], state["layer4.1.bn2.running_var"])


def test_hrnet_w18_imagenet_starts_hrnet18_and_its_classifier_is_left_out(tmp_path):
    hrnet, resnet = tmp_path / "hrnetv2_w18_imagenet_pretrained.pth", tmp_path / "resnet18.pth"
    state = _hrnet_w18_imagenet(hrnet)
    _torchvision_resnet18(resnet)
    model = ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0, pretrained=str(hrnet),
                        pose_pretrained=str(resnet))
    run = RunConfig(model=model, loss=None, augment=None)
    nets = _Optimisation.build(run, torch.device("cpu"), 1, None, None).nets  # a run's start, as train() makes it
    own = nets.depth.encoder.state_dict()
    assert all(torch.equal(own[k], v) for k, v in state.items() if k in own)
    assert "classifier.weight" not in own


@pytest.mark.parametrize("model, message", [
    (dict(width=0.5), r"conv1.weight is \(64, 3, 7, 7\) in this file and \(32, 3, 7, 7\) in the encoder; .* model.width 1"),
    (dict(encoder="hrnet18", decoder="diffnet"), "of the encoder's weights are not in this file"),
])
def test_a_file_that_does_not_fit_is_one_line(tmp_path, model, message):
    file = tmp_path / "resnet18.pth"
    _torchvision_resnet18(file)
    config = ModelConfig(**{"width": 1.0, "pose_width": 1.0, **model, "pretrained": str(file)})
    with pytest.raises(UwdepthError, match=message):
        imagenet_start(build_networks(config), config)


def test_a_missing_file_is_named(tmp_path):
    config = ModelConfig(pretrained=str(tmp_path / "nope.pth"))
    with pytest.raises(UwdepthError, match="nope.pth: ImageNet weights file not found"):
        imagenet_start(build_networks(config), config)


def test_without_a_twin_or_a_start_the_shared_start_names_what_to_download():
    from uwdepth.method import starts as stage

    paper = ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0)
    with pytest.raises(ConfigError, match=r"set train.init_from to DiffNet's diffnet_640x192 folder \(https://github"):
        stage.imagenet_or_refuse(paper, refuse=True)
    assert stage.imagenet_or_refuse(paper, refuse=False) == "random initialisation"
    assert stage.imagenet_or_refuse(ModelConfig(pretrained="x.pth"), refuse=True).startswith("ImageNet encoders")
