import cv2
import numpy as np
import torch

from uwdepth.data.augment import butterworth_highpass, color_jitter, homomorphic_filter


def _frame(seed=0, h=32, w=48):
    return np.random.default_rng(seed).integers(30, 220, (h, w, 3), dtype=np.uint8)


def test_zero_cutoff_is_identity():
    rgb = _frame()
    for variant in ("paper", "authors"):
        assert np.array_equal(homomorphic_filter(rgb, 0.0, variant=variant), rgb)


def test_butterworth_gain_hand_computed():
    H = butterworth_highpass(16, 16, cutoff=0.5, order=2)  # bin 4 of the 8 up to Nyquist
    assert H.shape == (16, 9)
    assert H[0, 0] == 1.0  # the mean log-luminance (exposure) is kept
    assert np.isclose(H[0, 4], 0.5)  # at F = F0 the gain is one half
    assert np.isclose(H[0, 2], 1 / (1 + 2.0**4)) and np.isclose(H[0, 8], 1 / (1 + 0.5**4))


def test_filter_removes_a_low_frequency_illumination_component():
    h, w = 64, 64
    yy, xx = np.mgrid[0:h, 0:w]
    texture = 0.5 + 0.1 * np.sign(np.sin(xx * 2 * np.pi * 16 / w))  # high frequency (16 cycles)
    light = np.exp(0.5 * np.cos(2 * np.pi * 1 * yy / h))  # one cycle of illumination over the frame
    grey = np.clip(texture * light / light.max(), 0, 1)
    rgb = np.repeat((grey * 255).astype(np.uint8)[..., None], 3, axis=2)
    out = homomorphic_filter(rgb, cutoff=6 / 32)  # 6 of the 32 bins up to Nyquist
    y_in = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV)[..., 0].astype(float)
    y_out = cv2.cvtColor(out, cv2.COLOR_RGB2YUV)[..., 0].astype(float)

    def band(y, fy, fx):
        return np.abs(np.fft.fft2(np.log(y / 255 + 1 / 255)))[fy, fx]

    assert band(y_out, 1, 0) < 0.1 * band(y_in, 1, 0)  # the illumination cycle is suppressed
    assert band(y_out, 0, 16) > 0.8 * band(y_in, 0, 16)  # the texture survives


def test_authors_variant_differs_and_stays_uint8():
    rgb = _frame(1)
    a, p = homomorphic_filter(rgb, 0.3, variant="authors"), homomorphic_filter(rgb, 0.3, variant="paper")
    assert a.dtype == np.uint8 and a.shape == rgb.shape and not np.array_equal(a, p)


def test_color_jitter_is_seeded_and_shared_across_frames():
    imgs = torch.rand(4, 3, 3, 8, 8)
    imgs[:, 1] = imgs[:, 0]
    a = color_jitter(imgs, torch.Generator().manual_seed(1), p=1.0)
    b = color_jitter(imgs, torch.Generator().manual_seed(1), p=1.0)
    assert torch.equal(a, b) and not torch.equal(a, imgs)
    assert torch.allclose(a[:, 0], a[:, 1])
    assert torch.equal(color_jitter(imgs, torch.Generator().manual_seed(1), p=0.0), imgs)
