"""Shape, naming and gradient checks for the depth and pose networks.

Everything runs at tiny sizes so the whole file stays well under 20 s on a
small CPU.
"""

from __future__ import annotations

import itertools

import pytest
import torch

from conftest import REPO
from uwdepth.config import load_params
from uwdepth.models import DepthNet, HRNetEncoder, PoseNet, ResnetEncoder, count_parameters, disp_to_depth
from uwdepth.models.hrnet import final_pyramid

ENCODERS = ("resnet18", "resnet34", "hrnet18")
DECODERS = ("monodepth2", "diffnet")
SMALL_H, SMALL_W = 32, 64

# torchvision's resnet18 has 11,689,512 parameters; the fc head (512*1000 +
# 1000) is not part of a depth encoder.
RESNET18_NO_FC_PARAMS = 11_176_512


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# DiffNet's decoder takes HRNet's feature lists only; Monodepth2's takes any encoder's pyramid.
PAIRS = [(e, d) for e, d in itertools.product(ENCODERS, DECODERS) if d != "diffnet" or e == "hrnet18"]


@pytest.mark.parametrize("encoder,decoder", PAIRS)
def test_depthnet_shapes_range_and_gradients(encoder, decoder):
    net = DepthNet(encoder, decoder, width=0.25)
    img = torch.rand(2, 3, SMALL_H, SMALL_W)
    outputs = net(img)

    assert set(outputs) == {("disp", s) for s in range(4)}
    for scale in range(4):
        disp = outputs[("disp", scale)]
        assert disp.shape == (2, 1, SMALL_H // 2**scale, SMALL_W // 2**scale)
        assert torch.all(disp > 0) and torch.all(disp < 1)

    # Every parameter must receive a gradient: an unused layer would be dead
    # weight and breaks DistributedDataParallel.
    sum(d.mean() for d in outputs.values()).backward()
    missing = [name for name, p in net.named_parameters() if p.grad is None]
    assert not missing, f"parameters without gradient: {missing}"
    assert all(torch.isfinite(p.grad).all() for p in net.parameters())


def test_the_diffnet_decoder_refuses_a_resnet_encoder_in_one_line():
    with pytest.raises(ValueError, match="use encoder hrnet18"):
        DepthNet("resnet18", "diffnet")


def test_hrnet_hands_over_diffnets_feature_lists():
    hrnet = HRNetEncoder(width=0.25)
    features = hrnet(torch.rand(1, 3, SMALL_H, SMALL_W))
    stem, b18, b36, b72, _ = hrnet.num_ch_enc
    assert [len(f) for f in features[1:4]] == [4, 3, 2]
    assert [f.shape[1] for f in features[1]] == [stem, b18, b18, b18]
    assert [f.shape[1] for f in features[2]] == [b36] * 3 and [f.shape[1] for f in features[3]] == [b72] * 2
    assert all(f.shape[-2:] == (SMALL_H // 4, SMALL_W // 4) for f in features[1])


def test_encoder_feature_strides_and_channels():
    img = torch.rand(1, 3, SMALL_H, SMALL_W)
    for encoder in (ResnetEncoder(18, width=0.25), HRNetEncoder(width=0.25)):
        features = final_pyramid(encoder(img))
        assert len(features) == 5
        for level, (feat, channels) in enumerate(zip(features, encoder.num_ch_enc)):
            stride = 2 ** (level + 1)
            assert feat.shape == (1, channels, SMALL_H // stride, SMALL_W // stride)


def test_encoder_channel_layouts_at_width_one():
    assert list(ResnetEncoder(18).num_ch_enc) == [64, 64, 128, 256, 512]
    assert list(HRNetEncoder().num_ch_enc) == [64, 18, 36, 72, 144]


def test_subset_of_scales():
    net = DepthNet("hrnet18", "diffnet", width=0.25, scales=(0, 2))
    outputs = net(torch.rand(1, 3, SMALL_H, SMALL_W))
    assert set(outputs) == {("disp", 0), ("disp", 2)}


@pytest.mark.parametrize("size", [(32, 60), (30, 64), (48, 64)])
def test_depthnet_rejects_sizes_not_multiple_of_32(size):
    net = DepthNet("resnet18", "monodepth2", width=0.25)
    with pytest.raises(ValueError, match="multiples of 32"):
        net(torch.rand(1, 3, *size))


def test_unknown_names_raise():
    with pytest.raises(ValueError):
        DepthNet("vgg16", "monodepth2")
    with pytest.raises(ValueError):
        DepthNet("resnet18", "unet")


def test_posenet_shapes_small_magnitude_and_gradients():
    net = PoseNet(18, width=0.25)
    axisangle, translation = net(torch.rand(3, 6, SMALL_H, SMALL_W))
    assert axisangle.shape == (3, 1, 1, 3)
    assert translation.shape == (3, 1, 1, 3)
    # The 0.01 output scaling keeps the initial motion near identity.
    assert axisangle.abs().max() < 0.1
    assert translation.abs().max() < 0.1

    (axisangle.sum() + translation.sum()).backward()
    assert all(p.grad is not None for p in net.parameters())


def test_posenet_one_call_for_two_pairs_equals_two_calls_statistics_included():
    torch.manual_seed(0)
    one, two = PoseNet(18, width=0.25), PoseNet(18, width=0.25)
    two.load_state_dict(one.state_dict())
    first, second = torch.rand(2, 6, SMALL_H, SMALL_W), torch.rand(2, 6, SMALL_H, SMALL_W) * 0.5
    stacked = one(torch.cat([first, second]), pairs=2)
    separate = [torch.cat(parts) for parts in zip(two(first), two(second))]
    for got, want in zip(stacked, separate):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)
    for (name, got), want in zip(one.state_dict().items(), two.state_dict().values()):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-7, msg=name)  # running averages too
    pooled = PoseNet(18, width=0.25)
    pooled.load_state_dict(two.state_dict())
    assert not torch.allclose(pooled(torch.cat([first, second]))[1], separate[1], rtol=1e-3, atol=1e-6)
    with pytest.raises(ValueError, match="equal batches"):
        one(torch.rand(3, 6, SMALL_H, SMALL_W), pairs=2)
    one.eval()  # running statistics: the split changes nothing
    torch.testing.assert_close(one(torch.cat([first, second]), pairs=2)[0], one(torch.cat([first, second]))[0])


def test_posenet_rejects_wrong_channels():
    net = PoseNet(18, width=0.25)
    with pytest.raises(ValueError):
        net(torch.rand(1, 3, SMALL_H, SMALL_W))


def test_resnet18_matches_monodepth2_checkpoint_layout():
    encoder = ResnetEncoder(18)
    keys = set(encoder.state_dict())
    for key in (
        "encoder.conv1.weight",
        "encoder.bn1.running_mean",
        "encoder.layer1.0.conv1.weight",
        "encoder.layer2.0.downsample.0.weight",
        "encoder.layer2.0.downsample.1.running_var",
        "encoder.layer4.1.bn2.running_var",
    ):
        assert key in keys
    # layer1 keeps 64 channels at stride 1, so it has no projection shortcut.
    assert "encoder.layer1.0.downsample.0.weight" not in keys
    assert encoder.state_dict()["encoder.conv1.weight"].shape == (64, 3, 7, 7)
    assert count_parameters(encoder) == RESNET18_NO_FC_PARAMS


def test_pose_encoder_and_decoder_layout():
    net = PoseNet(18)
    assert net.encoder.state_dict()["encoder.conv1.weight"].shape == (64, 6, 7, 7)
    decoder_keys = set(net.decoder.state_dict())
    assert decoder_keys == {f"net.{i}.{p}" for i in range(4) for p in ("weight", "bias")}
    # Two transforms, as Monodepth2's "separate_resnet" pose decoder predicts (the first is used).
    assert net.decoder.state_dict()["net.3.weight"].shape == (12, 256, 1, 1)


def test_monodepth2_decoder_layout():
    net = DepthNet("resnet18", "monodepth2")
    state = net.decoder.state_dict()
    assert state["decoder.0.conv.conv.weight"].shape == (256, 512, 3, 3)
    # Dispconv for scale 0 comes right after the ten upconv blocks.
    assert state["decoder.10.conv.weight"].shape == (1, 16, 3, 3)


def test_hrnet_diffnet_full_width_forward_backward():
    net = DepthNet("hrnet18", "diffnet", width=1.0)
    outputs = net(torch.rand(1, 3, 64, 96))
    assert outputs[("disp", 0)].shape == (1, 1, 64, 96)
    assert outputs[("disp", 3)].shape == (1, 1, 8, 12)
    outputs[("disp", 0)].mean().backward()
    assert net.encoder.conv1.weight.grad is not None


def test_disp_to_depth_values():
    min_depth, max_depth = 0.1, 100.0
    disp = torch.tensor([0.0, 1.0, 0.5])
    scaled, depth = disp_to_depth(disp, min_depth, max_depth)
    expected_scaled = torch.tensor([0.01, 10.0, 0.01 + 0.5 * (10.0 - 0.01)])
    assert torch.allclose(scaled, expected_scaled)
    assert torch.allclose(depth, 1.0 / expected_scaled)
    assert depth[0].item() == pytest.approx(max_depth)
    assert depth[1].item() == pytest.approx(min_depth)

    scaled_f, depth_f = disp_to_depth(0.0, 0.5, 20.0)
    assert scaled_f == pytest.approx(0.05)
    assert depth_f == pytest.approx(20.0)


def test_count_parameters():
    layer = torch.nn.Linear(3, 4)
    assert count_parameters(layer) == 16
    layer.bias.requires_grad_(False)
    assert count_parameters(layer, trainable_only=True) == 12


# ---------------------------------------------------------------- the small-map convolution
def _conv_grads(conv: torch.nn.Conv2d, x: torch.Tensor, grad_out: torch.Tensor, matmul: bool):
    x = x.clone().requires_grad_()
    conv.zero_grad(set_to_none=True)
    out = conv(x)
    assert (type(out.grad_fn).__name__ == "_MatmulWeightGradConvBackward") == matmul
    out.backward(grad_out)
    return out.detach(), x.grad, conv.weight.grad, None if conv.bias is None else conv.bias.grad


@pytest.mark.parametrize("kernel,stride,padding,bias,channels_last", [
    (3, 1, 1, False, ""), (3, 2, 1, True, ""), (3, 1, 0, True, "both"), (3, 2, 1, False, "both"),
    (3, 1, 1, True, "weight"), (1, 2, 0, False, "both")])  # the last: ResNet's downsampling shortcut
def test_small_map_conv_takes_the_matmul_gradient_and_equals_nn_conv2d(kernel, stride, padding, bias, channels_last):
    from uwdepth.models.conv import Conv2d, _weight_grad, prefers_matmul_weight_grad, runs_channels_last

    torch.manual_seed(0)
    fast = Conv2d(128, 64, kernel, stride=stride, padding=padding, bias=bias)
    plain = torch.nn.Conv2d(128, 64, kernel, stride=stride, padding=padding, bias=bias)
    plain.load_state_dict(fast.state_dict())
    x = torch.randn(2, 128, 3, 4)
    if channels_last == "both":
        x = x.to(memory_format=torch.channels_last)
    if channels_last:
        fast.to(memory_format=torch.channels_last)
        plain.to(memory_format=torch.channels_last)
    out_hw = plain(x).shape[-2:]
    assert prefers_matmul_weight_grad(x.shape, fast.weight.shape, out_hw, runs_channels_last(x, fast.weight))
    assert fast._matmul_backward(x)
    grad_out = torch.randn(2, 64, *out_hw)
    for got, want in zip(_conv_grads(fast, x, grad_out, True), _conv_grads(plain, x, grad_out, False)):
        if want is not None:
            torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5 * float(want.abs().max()))
    # built in the weight's own layout, so autograd need not convert it (a copy as slow as the product)
    grad_w = _weight_grad(grad_out, x, fast.weight, fast.stride, fast.padding)
    assert [st for st, n in zip(grad_w.stride(), grad_w.shape) if n > 1] == \
        [st for st, n in zip(fast.weight.stride(), grad_w.shape) if n > 1]  # a size-1 dim's stride is free
    # an input that needs no gradient (a network's first layer): the weight's still matches
    fast.zero_grad(set_to_none=True)
    plain.zero_grad(set_to_none=True)
    fast(x).backward(grad_out)
    plain(x).backward(grad_out)
    torch.testing.assert_close(fast.weight.grad, plain.weight.grad, rtol=1e-5,
                               atol=1e-5 * float(plain.weight.grad.abs().max()))


def test_large_maps_inference_and_other_convs_keep_nn_conv2d():
    from uwdepth.models.conv import Conv2d, runs_channels_last

    conv = Conv2d(16, 16, 3, padding=1)
    assert not conv._matmul_backward(torch.randn(8, 16, 32, 48))  # many positions: oneDNN's gradient
    small = torch.randn(1, 512, 2, 2)
    assert Conv2d(512, 16, 3, padding=1)._matmul_backward(small)
    with torch.no_grad():
        assert not Conv2d(512, 16, 3, padding=1)._matmul_backward(small)
    for other in (Conv2d(512, 16, 3, padding=1, groups=2), Conv2d(512, 16, 3, padding=2, dilation=2),
                  Conv2d(512, 16, 3, padding="same"), Conv2d(512, 16, 3, padding=1, padding_mode="reflect")):
        assert not other._matmul_backward(small)
    # The default networks at the default batch and size: channels_last, as they train, their last
    # stages' small maps take it; contiguous, with the stricter threshold, none does.
    params = load_params(REPO / "params.yaml")
    b, h, w = params.train.batch_size, params.preprocess.height, params.preprocess.width
    taken = []
    net = DepthNet(params.model.encoder, params.model.decoder, width=params.model.width)
    pose = PoseNet(18, width=params.model.pose_width)
    for module in list(net.modules()) + list(pose.modules()):
        if isinstance(module, Conv2d):
            module.register_forward_hook(lambda m, args, out: taken.append(m._matmul_backward(args[0])))
    net(torch.rand(b, 3, h, w))
    pose(torch.rand(b, 6, h, w))
    assert taken and not any(taken)
    taken.clear()
    net.to(memory_format=torch.channels_last)
    pose.to(memory_format=torch.channels_last)
    net(torch.rand(b, 3, h, w).to(memory_format=torch.channels_last))
    pose(torch.rand(b, 6, h, w).to(memory_format=torch.channels_last))
    assert any(taken) and not all(taken)
    # a 1x1 weight is stored alike both ways: its input decides
    shortcut = torch.empty(128, 64, 1, 1)
    assert runs_channels_last(torch.rand(8, 64, 4, 6).to(memory_format=torch.channels_last), shortcut)
    assert not runs_channels_last(torch.rand(8, 64, 4, 6), shortcut)
    # At full width the last stage's 512-channel 2x3 maps do.
    taken.clear()
    wide = DepthNet("resnet18", "monodepth2", width=1.0)
    for module in wide.modules():
        if isinstance(module, Conv2d):
            module.register_forward_hook(lambda m, args, out: taken.append(m._matmul_backward(args[0])))
    wide(torch.rand(8, 3, 64, 96))
    assert sum(taken) >= 3


def test_split_batches_restores_what_it_found_and_refuses_bad_splits():
    from uwdepth.models.batchnorm import SplitBatchNorm2d, split_batches

    net = PoseNet(18, width=0.25)
    layers = [m for m in net.modules() if isinstance(m, SplitBatchNorm2d)]
    with split_batches(net, 2):
        with split_batches(net.encoder, 3):
            assert {m.splits for m in layers} == {3}
        assert {m.splits for m in layers} == {2}
    assert {m.splits for m in layers} == {1}
    with pytest.raises(ValueError, match="splits must be"):
        with split_batches(net, 0):
            pass
    net.eval()
    with pytest.raises(ValueError, match="does not split into 2"):
        net(torch.rand(3, 6, SMALL_H, SMALL_W), pairs=2)
