"""Published Monodepth2 checkpoints, both ways: the original networks (the registry's monodepth2
package) save in their published layout, uwdepth loads those files and gives the same disparity;
a full-width model trained here loads into Monodepth2's own networks."""

import sys

import pytest
import torch

from uwdepth.models import checkpoint as ckpt
from uwdepth.models.nets import DepthNet, PoseNet
from uwdepth.tools.bench.monodepth2 import torchvision_stand_in


@pytest.fixture
def monodepth2(monkeypatch):
    """The original Monodepth2 networks package, imported over the stand-in."""
    vision = torchvision_stand_in()
    monkeypatch.setitem(sys.modules, "torchvision", vision)
    monkeypatch.setitem(sys.modules, "torchvision.models", vision.models)
    monkeypatch.setitem(sys.modules, "torchvision.models.resnet", vision.models.resnet)
    for name in ("networks", "layers"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    networks = pytest.importorskip("networks")  # the registry's monodepth2 package
    assert hasattr(networks, "DepthDecoder") and hasattr(networks, "PoseDecoder")
    return networks


def _randomise(*modules, seed=0):
    """Random weights and batch-norm statistics, so that equal outputs mean equal networks."""
    gen = torch.Generator().manual_seed(seed)
    for module in modules:
        for name, tensor in module.state_dict().items():
            if tensor.dtype.is_floating_point:
                noise = torch.rand(tensor.shape, generator=gen)
                tensor.copy_(0.5 + noise if name.endswith("running_var") else (noise - 0.5) * 0.2)


def _image():
    return torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(1))


def test_published_monodepth2_folder_loads_with_the_same_disparity(monodepth2, tmp_path):
    encoder = monodepth2.ResnetEncoder(18, False)
    decoder = monodepth2.DepthDecoder(encoder.num_ch_enc, scales=range(4))
    pose_encoder = monodepth2.ResnetEncoder(18, False, 2)
    pose_decoder = monodepth2.PoseDecoder(pose_encoder.num_ch_enc, num_input_features=1, num_frames_to_predict_for=2)
    _randomise(encoder, decoder, pose_encoder, pose_decoder)
    # The published layout: encoder.pth also holds the training size and use_stereo.
    torch.save({**encoder.state_dict(), "height": 64, "width": 96, "use_stereo": False}, tmp_path / "encoder.pth")
    torch.save(decoder.state_dict(), tmp_path / "depth.pth")
    torch.save(pose_encoder.state_dict(), tmp_path / "pose_encoder.pth")
    torch.save(pose_decoder.state_dict(), tmp_path / "pose.pth")

    net, info = ckpt.load_depth_model(tmp_path)  # no model.json: read from the files
    assert (info["encoder"], info["decoder"], info["model_width"], info["height"], info["width"]) == \
        ("resnet18", "monodepth2", 1.0, 64, 96)
    expected_keys = {k for k in encoder.state_dict() if not k.startswith("encoder.fc.")}
    assert set(net.encoder.state_dict()) == expected_keys
    assert {k: tuple(v.shape) for k, v in net.decoder.state_dict().items()} == \
        {k: tuple(v.shape) for k, v in decoder.state_dict().items()}
    x = _image()
    for module in (encoder, decoder):
        module.eval()
    with torch.no_grad():
        theirs = decoder(encoder(x))
        ours = net(x)
    for s in range(4):
        assert torch.allclose(ours[("disp", s)], theirs[("disp", s)], atol=1e-5), s

    pose = PoseNet(18, width=1.0).eval()
    ckpt.load_weights(tmp_path, DepthNet(width=1.0), pose)
    pair = torch.rand(1, 6, 64, 96, generator=torch.Generator().manual_seed(2))
    pose_encoder.eval()
    with torch.no_grad():
        axis_theirs, trans_theirs = pose_decoder([pose_encoder(pair)])
        axis_ours, trans_ours = pose(pair)
    assert torch.allclose(axis_ours, axis_theirs[:, :1], atol=1e-6)
    assert torch.allclose(trans_ours, trans_theirs[:, :1], atol=1e-6)


def test_a_model_trained_here_loads_in_monodepth2(monodepth2, tmp_path):
    depth, pose = DepthNet(width=1.0).eval(), PoseNet(18, width=1.0).eval()
    _randomise(depth, pose, seed=3)
    ckpt.save_weights(tmp_path, depth, pose, {"height": 64, "width": 96})
    encoder = monodepth2.ResnetEncoder(18, False)
    decoder = monodepth2.DepthDecoder(encoder.num_ch_enc, scales=range(4))
    loaded = torch.load(tmp_path / "encoder.pth", weights_only=True)
    # Monodepth2's own loading (test_simple.py): keep the keys its encoder has, then a strict load.
    encoder.load_state_dict({k: v for k, v in loaded.items() if k in encoder.state_dict()})
    decoder.load_state_dict(torch.load(tmp_path / "depth.pth", weights_only=True))
    pose_encoder = monodepth2.ResnetEncoder(18, False, 2)
    pose_encoder.load_state_dict(torch.load(tmp_path / "pose_encoder.pth", weights_only=True))
    monodepth2.PoseDecoder(pose_encoder.num_ch_enc, 1, 2).load_state_dict(torch.load(tmp_path / "pose.pth",
                                                                                      weights_only=True))
    x = _image()
    encoder.eval()
    decoder.eval()
    with torch.no_grad():
        assert torch.allclose(decoder(encoder(x))[("disp", 0)], depth(x)[("disp", 0)], atol=1e-5)


def test_a_foreign_folder_is_refused_clearly(tmp_path):
    from uwdepth.errors import UwdepthError

    torch.save({"something": torch.zeros(1), "height": 64, "width": 96}, tmp_path / "encoder.pth")
    torch.save({"x": torch.zeros(1)}, tmp_path / "depth.pth")
    with pytest.raises(UwdepthError, match="nor a published Monodepth2 or DiffNet one"):
        ckpt.read_model_info(tmp_path)


def test_uwdepth_predict_takes_a_published_folder_as_it_is(monodepth2, tmp_path):
    import cv2
    import numpy as np

    from uwdepth.tools import cli

    encoder = monodepth2.ResnetEncoder(18, False)
    decoder = monodepth2.DepthDecoder(encoder.num_ch_enc, scales=range(4))
    _randomise(encoder, decoder, seed=5)
    folder = tmp_path / "mono_640x192"
    folder.mkdir()
    torch.save({**encoder.state_dict(), "height": 64, "width": 96, "use_stereo": False}, folder / "encoder.pth")
    torch.save(decoder.state_dict(), folder / "depth.pth")
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "f0.png"), np.full((64, 96, 3), 90, np.uint8))
    assert cli.main(["predict", str(frames), "--model", str(folder), "--out", str(tmp_path / "out"), "--npy"]) == 0
    assert np.load(tmp_path / "out" / "npy" / "f0.npy").shape == (64, 96)


def test_uwdepth_export_takes_a_published_folder_and_a_failed_export_leaves_nothing(monodepth2, tmp_path):
    import json

    from uwdepth.errors import UwdepthError
    from uwdepth.tools import cli

    encoder = monodepth2.ResnetEncoder(18, False)
    decoder = monodepth2.DepthDecoder(encoder.num_ch_enc, scales=range(4))
    folder = tmp_path / "mono_640x192"
    folder.mkdir()
    torch.save({**encoder.state_dict(), "height": 64, "width": 96, "use_stereo": False}, folder / "encoder.pth")
    torch.save(decoder.state_dict(), folder / "depth.pth")
    with pytest.raises(UwdepthError, match="multiples of 32"):
        cli.main(["export", "--model", str(folder), "--out", str(tmp_path / "bad"), "--height", "50"])
    assert not (tmp_path / "bad").exists() and not list(tmp_path.glob(".tmp-*"))
    assert cli.main(["export", "--model", str(folder), "--out", str(tmp_path / "export")]) == 0
    assert json.loads((tmp_path / "export" / "model.json").read_text())["published"] == "monodepth2"
    assert {"depth.pt2", "depth.onnx", "export.json"} <= {p.name for p in (tmp_path / "export").iterdir()}
