"""DiffNet's HRNet-18 and decoder against a reference made from DiffNet's own code
(tests/fixtures/make_diffnet_reference.py says how), and DiffNet folders loaded every way."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from uwdepth.models import DepthNet, PoseNet
from uwdepth.models import checkpoint as ckpt

FIXTURES = Path(__file__).parent / "fixtures"
sys.path.insert(0, str(FIXTURES))
from make_diffnet_reference import SIZE, fill_by_rule, reference_image  # noqa: E402

REFERENCE = json.loads((FIXTURES / "diffnet_reference.json").read_text())
DISPARITIES = np.load(FIXTURES / "diffnet_reference.npz")


def _diffnet() -> DepthNet:
    net = DepthNet("hrnet18", "diffnet", width=1.0)
    fill_by_rule(net.encoder)
    fill_by_rule(net.decoder)
    return net.eval()


@pytest.mark.parametrize("part", ["encoder", "decoder"])
def test_names_and_shapes_are_diffnets_in_its_order(part):
    ours = [[k, list(v.shape)] for k, v in getattr(DepthNet("hrnet18", "diffnet"), part).state_dict().items()]
    assert ours == REFERENCE["state_dict"][part]


def test_the_same_weights_give_diffnets_disparity_at_every_scale():
    assert np.array_equal(reference_image().numpy(), DISPARITIES["image"])
    with torch.no_grad():
        out = _diffnet()(reference_image())
    for s in range(4):
        expected = DISPARITIES[f"disp{s}"]
        assert out[("disp", s)].shape == expected.shape
        np.testing.assert_allclose(out[("disp", s)].numpy(), expected, rtol=0, atol=1e-5)
        assert expected.std() > 1e-3  # the reference is not saturated: a wrong layer would show


def _diffnet_folder(folder: Path, with_pose: bool = True, extra: dict | None = None) -> Path:
    """A folder as DiffNet's trainer saves one: encoder.pth with height, width, use_stereo."""
    folder.mkdir(parents=True)
    net = _diffnet()
    encoder = dict(net.encoder.state_dict(), height=SIZE[0], width=SIZE[1], use_stereo=False)
    torch.save(encoder, folder / "encoder.pth")
    torch.save(net.decoder.state_dict(), folder / "depth.pth")
    if with_pose:
        pose = PoseNet(18, width=1.0)
        torch.save(pose.encoder.state_dict(), folder / "pose_encoder.pth")
        torch.save(pose.decoder.state_dict(), folder / "pose.pth")
    for name, state in (extra or {}).items():
        torch.save(state, folder / name)
    return folder


def test_a_diffnet_folder_is_recognised_from_its_files_and_loads_strictly(tmp_path):
    folder = _diffnet_folder(tmp_path / "diffnet_640x192", with_pose=False)
    info = ckpt.read_model_info(folder)
    assert (info["encoder"], info["decoder"], info["model_width"]) == ("hrnet18", "diffnet", 1.0)
    assert (info["height"], info["width"], info["published"]) == (SIZE[0], SIZE[1], "diffnet")
    net, _ = ckpt.load_depth_model(folder)  # no pose files: predict, evaluate and export need none
    with torch.no_grad():
        out = net(reference_image())
    np.testing.assert_allclose(out[("disp", 0)].numpy(), DISPARITIES["disp0"], rtol=0, atol=1e-5)


def test_the_authors_extra_heads_are_ignored_and_named(tmp_path, capsys):
    folder = _diffnet_folder(tmp_path / "authors", extra={"recon.pth": {"model.0.weight": torch.zeros(16, 3, 3, 3)}})
    net, _ = ckpt.load_depth_model(folder)
    assert "recon.pth" in capsys.readouterr().err


def test_a_folder_of_neither_kind_is_refused_in_one_line(tmp_path):
    folder = tmp_path / "other"
    folder.mkdir()
    torch.save({"foo.weight": torch.zeros(1)}, folder / "encoder.pth")
    torch.save({"bar.weight": torch.zeros(1)}, folder / "depth.pth")
    with pytest.raises(ckpt.UwdepthError, match="nor a published Monodepth2 or DiffNet one"):
        ckpt.read_model_info(folder)


def _png(folder: Path) -> Path:
    import cv2

    folder.mkdir()
    rgb = np.round(reference_image()[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    cv2.imwrite(str(folder / "f0.png"), rgb[..., ::-1])
    return folder


def test_uwdepth_predict_on_a_diffnet_folder_gives_diffnets_depth(tmp_path):
    from uwdepth.models import disp_to_depth
    from uwdepth.tools import cli

    folder = _diffnet_folder(tmp_path / "diffnet_640x192", with_pose=False)
    assert cli.main(["predict", str(_png(tmp_path / "frames")), "--model", str(folder), "--out",
                     str(tmp_path / "out"), "--npy", "--device", "cpu"]) == 0
    ours = np.load(tmp_path / "out" / "npy" / "f0.npy")
    _, theirs = disp_to_depth(DISPARITIES["disp0"][0, 0].astype(np.float64), *ckpt.PUBLISHED_DEPTH_RANGE)
    np.testing.assert_allclose(ours / np.median(ours), theirs / np.median(theirs), rtol=1e-3)


@pytest.mark.slow  # tracing HRNet's 1800 tensors for torch.export and ONNX takes about 90 s
def test_uwdepth_export_takes_a_diffnet_folder(tmp_path):
    from uwdepth.tools import cli

    folder = _diffnet_folder(tmp_path / "diffnet_640x192", with_pose=False)
    assert cli.main(["export", "--model", str(folder), "--out", str(tmp_path / "export")]) == 0
    assert json.loads((tmp_path / "export" / "model.json").read_text())["published"] == "diffnet"
    assert {"depth.pt2", "depth.onnx"} <= {p.name for p in (tmp_path / "export").iterdir()}


def test_training_starts_from_a_diffnet_folder(tiny_cache, tmp_path):
    from test_train import _run
    from uwdepth.config import ModelConfig
    from uwdepth.data.cache import Cache
    from uwdepth.method.train import train

    folder = _diffnet_folder(tmp_path / "diffnet_640x192")
    run = _run(model=ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0), steps=1,
               batch_size=1)
    train(run, Cache(tiny_cache / "cache"), tmp_path / "out", tmp_path / "ck", init_from=folder, progress=False)
    trained = torch.load(tmp_path / "out" / "encoder.pth", weights_only=True)
    start = torch.load(folder / "encoder.pth", weights_only=True)
    moved = [k for k in start if isinstance(start[k], torch.Tensor) and start[k].is_floating_point()
             and not torch.equal(start[k], trained[k])]
    assert moved and set(trained) == set(start)  # it started there, trained, and saved DiffNet's layout


def test_uwdepth_evaluate_takes_a_diffnet_folder(tmp_path):
    from conftest import write_flsea_scene
    from uwdepth.tools import cli

    folder = _diffnet_folder(tmp_path / "diffnet_640x192", with_pose=False)
    write_flsea_scene(tmp_path / "FLSea", "tiny_canyon", frames=2, size=(121, 76))
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--model", str(folder), "--data", str(tmp_path / "FLSea"), "--out", str(out),
                     "--device", "cpu"]) == 0
    assert json.loads((out / "metrics.json").read_text())["overall"]["abs_rel"] > 0
