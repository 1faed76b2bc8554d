"""UW-Net: the generators' and discriminators' shapes, its losses by hand, the RGB-D reader, resume."""

import cv2
import numpy as np
import pytest
import torch

from uwdepth.data import rgbd
from uwdepth.errors import UwdepthError
from uwdepth.method.domain_transfer import ImageHistory, UwnetRun, cycle_loss, lsgan, predict_depth, train_uwnet
from uwdepth.models.uwnet import DenseGenerator, PatchDiscriminator, UWNet, channel_from_depth, depth_from_channel

SMALL = dict(blocks=2, growth=4, stem=8, head=8, residual=1)


def test_generators_map_between_three_and_four_channels():
    nets = UWNet(disc_base=8, **SMALL)
    water = torch.rand(2, 3, 32, 48) * 2 - 1
    rgbd_out = nets.to_rgbd(water)
    assert rgbd_out.shape == (2, 4, 32, 48) and rgbd_out.abs().max() <= 1
    assert nets.to_water(rgbd_out).shape == (2, 3, 32, 48)
    assert nets.judge_rgbd(rgbd_out).shape == (2, 1, 1, 2)  # 32x48 / 16, then a 4x4 stride-1 conv
    assert nets.judge_water(water).shape[:2] == (2, 1)


def test_the_authors_generator_layout_has_their_channel_counts():
    """FC-DenseNet56 as the authors build it: 32 -> 80 -> 128 -> 176 -> 224 -> 272 on the way down."""
    gen = DenseGenerator(3, 4)
    assert [b.layers[-1].conv.in_channels + 12 for b in gen.down] == [80, 128, 176, 224, 272]
    assert gen.head[0].in_channels == 176  # the top block's input and its new features
    with pytest.raises(ValueError, match="multiples of 32"):
        gen(torch.zeros(1, 3, 48, 48))


def test_patch_discriminator_scores_patches():
    assert PatchDiscriminator(3, base=4)(torch.zeros(1, 3, 64, 96)).shape == (1, 1, 3, 5)


def test_lsgan_and_cycle_losses_by_hand():
    scores = torch.tensor([0.0, 0.5, 2.0])
    assert float(lsgan(scores, True)) == pytest.approx((1 + 0.25 + 1) / 3)
    assert float(lsgan(scores, False)) == pytest.approx((0 + 0.25 + 4) / 3)
    a = torch.tensor([[[[1.0, -1.0]]], [[[0.5, 0.0]]]])
    b = torch.tensor([[[[0.0, -1.0]]], [[[0.0, 1.0]]]])
    assert float(cycle_loss(a, b)) == pytest.approx((1 + 0 + 0.5 + 1) / 4)


def test_depth_channel_convention():
    depth = torch.tensor([0.0, 3.0, 7.5, 15.0, 40.0])
    channel = channel_from_depth(depth, 15.0)
    assert channel.tolist() == pytest.approx([1.0, -0.6, 0.0, 1.0, 1.0])  # no depth and beyond: far
    assert depth_from_channel(torch.tensor([-1.0, 0.0, 1.0, 3.0]), 15.0).tolist() == [0.0, 7.5, 15.0, 15.0]


def test_image_history_keeps_a_pool():
    history = ImageHistory(2)
    rng = np.random.default_rng(0)
    first = history.query(torch.zeros(2, 1, 1, 1), rng)
    assert torch.equal(first, torch.zeros(2, 1, 1, 1)) and len(history.images) == 2
    later = history.query(torch.ones(8, 1, 1, 1), rng)
    assert len(history.images) == 2 and set(later.flatten().tolist()) <= {0.0, 1.0}
    assert 0.0 in later.flatten().tolist()  # some stored fakes came back


def _tiny_data(n=6):
    rng = np.random.default_rng(0)
    water = rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8)
    rgb = rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8)
    depth = rng.uniform(0, 10, (n, 32, 32)).astype(np.float32)
    return water, rgb, depth


def test_resumed_training_ends_with_the_same_weights(tmp_path):
    run = UwnetRun(steps=4, batch_size=2, blocks=2, growth=4, head=8, pool_size=2, checkpoint_every=2, log_every=1)
    water, rgb, depth = _tiny_data()
    train_uwnet(run, water, rgb, depth, tmp_path / "straight", checkpoint_dir=tmp_path / "ck_a", progress=False)

    def crash(step, terms):
        if step == 3:
            raise KeyboardInterrupt  # killed after the step-2 checkpoint
    with pytest.raises(KeyboardInterrupt):
        train_uwnet(run, water, rgb, depth, tmp_path / "resumed", checkpoint_dir=tmp_path / "ck_b", log=crash,
                    progress=False)
    summary = train_uwnet(run, water, rgb, depth, tmp_path / "resumed", checkpoint_dir=tmp_path / "ck_b",
                          progress=False)
    assert summary["resumed_from"] == 2
    a = torch.load(tmp_path / "straight" / "uwnet.pth", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "uwnet.pth", weights_only=True)
    for part in ("to_rgbd", "to_water"):
        assert all(torch.equal(a[part][k], b[part][k]) for k in a[part])
    sa = torch.load(tmp_path / "ck_a" / "state.pt", weights_only=True)
    sb = torch.load(tmp_path / "ck_b" / "state.pt", weights_only=True)
    assert all(torch.equal(sa["nets"][k], sb["nets"][k]) for k in sa["nets"])  # discriminators too
    for opt_a, opt_b in zip(sa["optimizers"], sb["optimizers"]):
        for slot in opt_a["state"]:
            assert all(torch.equal(opt_a["state"][slot][k], opt_b["state"][slot][k]) for k in ("exp_avg", "exp_avg_sq"))


def test_predicted_depth_is_in_the_rgbd_range():
    water, _, _ = _tiny_data()
    depth_out = predict_depth(UWNet(**SMALL).to_rgbd.eval(), water, 15.0)
    assert depth_out.shape == (6, 32, 32) and (depth_out > 0).all() and (depth_out <= 15).all()


def _write_pair(root, stem, depth_ext=".png", shape=(20, 30)):
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / "rgb" / f"{stem}.png"), np.full((*shape, 3), 100, np.uint8))
    if depth_ext == ".png":
        cv2.imwrite(str(root / "depth" / f"{stem}.png"), np.full(shape, 2500, np.uint16))
    else:
        np.save(root / "depth" / f"{stem}.npy", np.full(shape, 2.5, np.float32))


def test_rgbd_folder_reads_millimetre_pngs_and_npy(tmp_path):
    _write_pair(tmp_path, "a", ".png")
    rgb, depth = rgbd.read_rgbd_folder(tmp_path, 0.001, 16, 8)
    assert rgb.shape == (1, 8, 16, 3) and depth.shape == (1, 8, 16) and depth.max() == pytest.approx(2.5)
    _write_pair(tmp_path / "n", "b", ".npy")
    assert rgbd.read_rgbd_folder(tmp_path / "n", 1.0, 16, 8)[1].max() == pytest.approx(2.5)


@pytest.mark.parametrize("fault, message", [
    ("no_depth_dir", "missing depth folder"),
    ("unpaired", "b.png: has no depth map"),
    ("size", "depth map is 10x5, its image is 30x20"),
    ("negative", "negative values"),
    ("empty", "depth map is an empty file"),
    ("colour_depth", "single-channel"),
])
def test_bad_rgbd_folders_are_refused(tmp_path, fault, message):
    _write_pair(tmp_path, "a")
    if fault == "no_depth_dir":
        import shutil

        shutil.rmtree(tmp_path / "depth")
    elif fault == "unpaired":
        cv2.imwrite(str(tmp_path / "rgb" / "b.png"), np.zeros((20, 30, 3), np.uint8))
    elif fault == "size":
        cv2.imwrite(str(tmp_path / "depth" / "a.png"), np.zeros((5, 10), np.uint16))
    elif fault == "negative":
        (tmp_path / "depth" / "a.png").unlink()
        np.save(tmp_path / "depth" / "a.npy", -np.ones((20, 30), np.float32))
    elif fault == "empty":
        (tmp_path / "depth" / "a.png").write_bytes(b"")
    elif fault == "colour_depth":
        cv2.imwrite(str(tmp_path / "depth" / "a.png"), np.zeros((20, 30, 3), np.uint8))
    with pytest.raises(UwdepthError, match=message):
        rgbd.read_rgbd_folder(tmp_path, 0.001, 16, 8)
