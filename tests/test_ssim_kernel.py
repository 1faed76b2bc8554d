"""The SSIM and photometric-error kernels (uwdepth.method.ssim): SSIM by hand and against a
per-moment reference, the hand-written backward against autograd and Monodepth2's pools, the box
filter's transpose, float32 under autocast."""

import pytest
import torch

from uwdepth.method.losses import photometric_error
from uwdepth.method.ssim import _box3_valid, _box3_valid_adjoint, _PhotometricError, ssim_loss
from uwdepth.tools.bench.reference import reference_ssim


def test_ssim_of_identical_images_is_zero_and_hand_computed_otherwise():
    x = torch.rand(1, 3, 6, 7)
    assert torch.allclose(ssim_loss(x, x), torch.zeros_like(x), atol=1e-6)
    # Constant images a and b: sigma = 0, so SSIM = (2ab + C1) / (a^2 + b^2 + C1).
    a, b, c1 = 0.2, 0.6, 0.01**2
    expected = (1 - (2 * a * b + c1) / (a * a + b * b + c1)) / 2
    got = ssim_loss(torch.full((1, 1, 5, 5), a), torch.full((1, 1, 5, 5), b))
    assert torch.allclose(got, torch.full_like(got, expected), atol=2e-5)  # float32 moments


def test_ssim_matches_per_moment_reference():
    torch.manual_seed(0)
    x, y = torch.rand(2, 3, 8, 9), torch.rand(2, 3, 8, 9)
    assert torch.allclose(ssim_loss(x, y), reference_ssim(x, y), atol=1e-6)


def test_photometric_errors_hand_written_backward_is_its_derivative():
    """gradcheck in float64 over predictions of one target, the target taking no gradient; alpha 0
    and 1 isolate SSIM and L1, 0.15 mixes them; 16 planes of 9 moment channels take the box
    filters' regrouped path, 2 x 2 the plain one."""
    torch.manual_seed(0)
    for n, b, h, w, alphas in ((2, 2, 5, 6, (0.0, 0.15, 1.0)), (4, 4, 3, 4, (0.15,))):
        x = torch.rand(n, b, 3, h, w, dtype=torch.float64, requires_grad=True)
        y = torch.rand(b, 3, h, w, dtype=torch.float64)
        for alpha in alphas:
            assert torch.autograd.gradcheck(lambda pred: _PhotometricError.apply(pred, y, alpha), (x,))
        if n == 2:
            assert torch.autograd.gradcheck(lambda pred: photometric_error(pred, y, 0.15), (x,))
            assert torch.autograd.gradcheck(lambda pred: ssim_loss(pred, y), (x,))
    for fn in (ssim_loss, lambda a, b: photometric_error(a, b, 0.15)):
        with pytest.raises(ValueError, match="takes no gradient"):
            fn(x[0], y.clone().requires_grad_())


def test_photometric_error_equals_the_reference_in_value_and_gradient():
    """The hand-written backward against autograd through Monodepth2's five separate pools."""
    from uwdepth.tools.bench.reference import _reference_photometric

    torch.manual_seed(1)
    x = torch.rand(3, 2, 3, 8, 9, requires_grad=True)
    y = torch.rand(2, 3, 8, 9)
    weights = torch.rand(3, 2, 1, 8, 9)
    fast = photometric_error(x, y, 0.15)
    (fast_grad,) = torch.autograd.grad((fast * weights).sum(), x)
    plain = torch.stack([_reference_photometric(x[i], y, 0.15) for i in range(3)])
    (plain_grad,) = torch.autograd.grad((plain * weights).sum(), x)
    assert torch.allclose(fast, plain, atol=1e-6)
    assert float((fast_grad - plain_grad).norm()) <= 1e-5 * float(plain_grad.norm())


@pytest.mark.parametrize("planes", [4, 16])  # x 9 channels: the plain and the regrouped depthwise path
def test_the_box_filters_transpose_is_its_adjoint(planes):
    """<box(P), G> = <P, box^T(G)> for every P and G: the backward's box filter is exact."""
    torch.manual_seed(0)
    padded = torch.rand(planes, 9, 7, 8, dtype=torch.float64)
    grad = torch.rand(planes, 9, 5, 6, dtype=torch.float64)
    assert _box3_valid_adjoint(grad).shape == padded.shape
    assert float((_box3_valid(padded) * grad).sum()) == pytest.approx(float((padded * _box3_valid_adjoint(grad)).sum()),
                                                                     rel=1e-12)


def test_the_photometric_error_is_fp32_under_autocast():
    """Its backward runs outside autocast, so its forward must too: the value and the gradient
    are then one function's."""
    torch.manual_seed(0)
    x = torch.rand(2, 1, 3, 6, 7, requires_grad=True)
    y = torch.rand(1, 3, 6, 7)
    weights = torch.rand(2, 1, 1, 6, 7)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under = photometric_error(x, y, 0.15)
        (grad_under,) = torch.autograd.grad((under * weights).sum(), x)  # a backward inside autocast too
    plain = photometric_error(x, y, 0.15)
    (grad_plain,) = torch.autograd.grad((plain * weights).sum(), x)
    assert under.dtype == torch.float32 and torch.equal(under, plain)
    assert torch.equal(grad_under, grad_plain)
    double = torch.rand(1, 1, 3, 4, 5, dtype=torch.float64)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # float64 stays float64
        assert photometric_error(double, double[0], 0.15).dtype == torch.float64


def test_the_loss_module_holds_no_kernel_code():
    """method/losses.py reads like the paper: no autograd function, no hand-written backward, no
    convolution; the kernels live here."""
    import inspect

    from uwdepth.method import losses

    source = inspect.getsource(losses)
    kernel_words = ("autograd.Function", "def backward", "conv2d", "once_differentiable")
    assert not [word for word in kernel_words if word in source]
