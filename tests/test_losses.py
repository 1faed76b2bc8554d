import numpy as np
import pytest
import torch

from uwdepth.config import CorrConfig, LossConfig
from uwdepth.data.physics import ulap_prior
from uwdepth.method.losses import (
    correlation_loss,
    local_variation_weight,
    photometric_error,
    self_supervised_loss,
    smoothness_loss,
)


def test_photometric_error_weights_l1_and_ssim():
    a, b = 0.2, 0.6
    x, y = torch.full((1, 3, 4, 4), a), torch.full((1, 3, 4, 4), b)
    l1 = 0.4
    # Constant images: no variance, so SSIM = (2ab + C1) / (a^2 + b^2 + C1) and its loss is (1 - SSIM) / 2.
    s = (1 - (2 * a * b + 0.01**2) / (a * a + b * b + 0.01**2)) / 2
    for alpha in (0.0, 0.1, 0.15, 1.0):
        got = photometric_error(x, y, alpha)
        assert got.shape == (1, 1, 4, 4)
        assert torch.allclose(got, torch.full_like(got, alpha * l1 + (1 - alpha) * s), atol=2e-5)


def test_lvw_hand_computed_and_normalised():
    img = torch.zeros(1, 3, 9, 9)
    img[:, :, 4, 4] = 1.0  # one bright pixel: variance inside 3x3 windows around it
    w = local_variation_weight(img, kernel=3)
    assert w.shape == (1, 1, 9, 9)
    assert float(w.max()) == pytest.approx(1.0) and float(w.min()) == pytest.approx(0.0)
    # a 3x3 window holding the pixel: E[x^2] - E[x]^2 = 1/9 - 1/81 everywhere it is covered
    assert torch.all(w[0, 0, 3:6, 3:6] == 1.0) and w[0, 0, 0, 0] == 0.0


def test_lvw_batch_normalisation_uses_one_range():
    img = torch.rand(2, 3, 16, 16)
    img[1] *= 0.1  # a low-contrast image
    per_image = local_variation_weight(img, kernel=5, normalize="image")
    batch = local_variation_weight(img, kernel=5, normalize="batch")
    assert float(per_image[1].max()) == pytest.approx(1.0)
    assert float(batch[1].max()) < 0.1 and float(batch.max()) == pytest.approx(1.0)


def test_correlation_loss_hand_computed():
    depth = torch.tensor([1.0, 2.0, 3.0, 4.0]).view(1, 1, 2, 2)
    assert float(correlation_loss(depth, depth * 3 + 1)) == pytest.approx(0.0, abs=1e-6)
    assert float(correlation_loss(depth, -depth)) == pytest.approx(2.0, abs=1e-6)
    prior = torch.tensor([1.0, 3.0, 2.0, 4.0]).view(1, 1, 2, 2)
    r = np.corrcoef([1, 2, 3, 4], [1, 3, 2, 4])[0, 1]
    assert float(correlation_loss(depth, prior)) == pytest.approx(1 - r, abs=1e-6)


def test_correlation_loss_image_vs_batch_reduction():
    a = torch.tensor([1.0, 2.0, 3.0, 4.0]).view(1, 1, 2, 2)
    depth = torch.cat([a, a + 10])
    prior = torch.cat([a, -a + 20])  # per image: r = 1 and r = -1
    assert float(correlation_loss(depth, prior, "image")) == pytest.approx(1.0, abs=1e-6)
    flat_r = np.corrcoef(depth.flatten().numpy(), prior.flatten().numpy())[0, 1]
    assert float(correlation_loss(depth, prior, "batch")) == pytest.approx(1 - flat_r, abs=1e-6)


def test_ulap_prior_numpy_and_torch_agree():
    rgb = np.random.default_rng(0).random((5, 6, 3)).astype(np.float32)
    u_np = ulap_prior(rgb, channel_axis=-1)
    u_t = ulap_prior(torch.from_numpy(rgb).permute(2, 0, 1)[None])[0]
    assert np.allclose(u_np, np.maximum(rgb[..., 2], rgb[..., 1]) - rgb[..., 0])
    assert np.allclose(u_t.numpy(), u_np)


def test_smoothness_zero_for_constant_disparity():
    assert float(smoothness_loss(torch.full((1, 1, 4, 4), 0.3), torch.rand(1, 3, 4, 4))) == pytest.approx(0.0)


def test_automask_picks_identity_when_warp_is_worse():
    target = torch.rand(1, 3, 8, 8)
    sources = target.clone().unsqueeze(0)  # a static scene: identity reprojection is perfect
    warped = torch.rand(1, 1, 1, 3, 8, 8)
    disps = [torch.full((1, 1, 8, 8), 0.5)]
    prior = torch.rand(1, 1, 8, 8)
    on = self_supervised_loss(warped, sources, target, disps, torch.ones(1, 1, 8, 8), prior=prior,
                              config=LossConfig(automask=True))
    off = self_supervised_loss(warped, sources, target, disps, torch.ones(1, 1, 8, 8), prior=prior,
                               config=LossConfig(automask=False))
    assert float(on["reprojection"]) < 1e-6 < float(off["reprojection"])
    with_corr = self_supervised_loss(warped, sources, target, disps, torch.rand(1, 1, 8, 8), prior=prior,
                                     config=LossConfig(automask=True, corr=CorrConfig(enabled=True, weight=0.5)))
    assert float(with_corr["loss"]) == pytest.approx(float(with_corr["reprojection"] + with_corr["smoothness"]
                                                           + 0.5 * with_corr["corr"]), rel=1e-6)


@pytest.mark.parametrize("lvw, automask, mean_one, channels_last", [(True, True, False, False), (False, False, False, False),
                                                                   (True, False, True, False), (True, True, False, True)])
def test_the_training_step_equals_the_plain_reference_in_loss_and_gradients(lvw, automask, mean_one, channels_last):
    """The fast path (the photometric error's own backward, un-warped sources without a graph,
    pooled target moments, depthwise box filters, one grid_sample, and with channels_last networks
    the matrix-product weight gradients) against the benchmark's plain loop over scales and
    sources, fp32."""
    from uwdepth.config import CorrConfig, LvwConfig, ModelConfig
    from uwdepth.method.train import training_losses
    from uwdepth.models.build import build_networks
    from uwdepth.tools.bench.measure import _synthetic_batch, _weight_grads_by_matmul
    from uwdepth.tools.bench.reference import reference_losses

    model = ModelConfig()
    config = LossConfig(automask=automask, lvw=LvwConfig(enabled=lvw, kernel=5, mean_one=mean_one), corr=CorrConfig(enabled=True))
    torch.manual_seed(0)
    nets = build_networks(model)
    if channels_last:  # as training runs them
        nets.depth.to(memory_format=torch.channels_last)
        nets.pose.to(memory_format=torch.channels_last)
    batch = _synthetic_batch(2, 32, 64)
    noise = torch.randn(2, 2, 1, 32, 64, generator=torch.Generator().manual_seed(1)) * 1e-5
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())

    def loss_and_grads(fn):
        loss = fn()
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        return float(loss.detach()), grads

    fast, fast_grads = loss_and_grads(lambda: training_losses(nets.depth, nets.pose, batch, config, model,
                                                              frame_ids=(0, -1, 1),
                                                              noise_generator=torch.Generator().manual_seed(1))["loss"])
    with _weight_grads_by_matmul(False):  # the reference's weight gradients all oneDNN's
        plain, plain_grads = loss_and_grads(lambda: reference_losses(nets.depth, nets.pose, batch, config, model,
                                                                     frame_ids=(0, -1, 1), noise=noise))
    assert fast == pytest.approx(plain, rel=1e-5)
    pairs = [(a, b) for a, b in zip(fast_grads, plain_grads) if b is not None]
    fast_all, plain_all = torch.cat([a.flatten() for a, _ in pairs]), torch.cat([b.flatten() for _, b in pairs])
    assert float((fast_all - plain_all).norm()) <= 1e-5 * float(plain_all.norm())  # the whole gradient
    for a, b in pairs:  # and each tensor, within fp32 summation-order noise
        assert float((a - b).norm()) <= 1e-4 * float(b.norm()) + 1e-12
