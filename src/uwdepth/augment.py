"""Augmentation: Monodepth2's colour jitter and flip, and the paper's homomorphic filter.

The homomorphic filter is applied offline by the preprocess stage (several seeded
cutoffs per training frame) so training never waits for FFTs; jitter and flip run
on the batch.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import torch

LOG_EPS = 1.0 / 255.0  # keeps log() finite on black pixels


@functools.lru_cache(maxsize=64)
def butterworth_highpass(height: int, width: int, cutoff: float, order: int = 2) -> np.ndarray:
    """H = 1 / (1 + (F0 / F)^(2n)) on the half spectrum of ``np.fft.rfft2``.

    F is the distance (in frequency-index units) to the centre of the shifted
    spectrum. The DC term is kept at 1: the paper's formula is undefined there, and
    keeping it preserves the frame's mean log-luminance (its exposure).
    Returns [H, W//2+1] float64, cached per size and cutoff.
    """
    fy = np.fft.fftfreq(height) * height
    fx = np.fft.rfftfreq(width) * width
    dist = np.sqrt(fy[:, None] ** 2 + fx[None, :] ** 2)
    with np.errstate(divide="ignore"):
        gain = 1.0 / (1.0 + (cutoff / dist) ** (2 * order))
    gain[0, 0] = 1.0
    gain.setflags(write=False)
    return gain


def homomorphic_filter(rgb_uint8: np.ndarray, cutoff: float, order: int = 2, variant: str = "paper") -> np.ndarray:
    """Homomorphic filtering of luminance: suppress slowly varying illumination.

    rgb_uint8: [H,W,3] uint8 RGB. cutoff: F0 in frequency-index units of this image
    (0 returns the input unchanged). variant "paper": YUV, log, Butterworth high-pass,
    exp; variant "authors": YCrCb, log1p, emphasis filter 0.5 + 1.5 * high-pass, expm1
    (the authors' public code). Returns [H,W,3] uint8.
    """
    if cutoff <= 0:
        return rgb_uint8.copy()
    h, w = rgb_uint8.shape[:2]
    highpass = butterworth_highpass(h, w, float(cutoff), order)
    if variant == "paper":
        yuv = cv2.cvtColor(rgb_uint8, cv2.COLOR_RGB2YUV).astype(np.float32)
        log_y = np.log(yuv[..., 0] / 255.0 + LOG_EPS)
        filtered = np.fft.irfft2(np.fft.rfft2(log_y) * highpass, s=(h, w))
        yuv[..., 0] = np.clip((np.exp(filtered) - LOG_EPS) * 255.0, 0, 255)
        return cv2.cvtColor(np.round(yuv).astype(np.uint8), cv2.COLOR_YUV2RGB)
    if variant == "authors":
        ycrcb = cv2.cvtColor(rgb_uint8, cv2.COLOR_RGB2YCrCb).astype(np.float32)
        log_y = np.log1p(ycrcb[..., 0])
        filtered = np.fft.irfft2(np.fft.rfft2(log_y) * (0.5 + 1.5 * _without_dc_exemption(highpass)), s=(h, w))
        ycrcb[..., 0] = np.clip(np.expm1(filtered), 0, 255)
        return cv2.cvtColor(np.round(ycrcb).astype(np.uint8), cv2.COLOR_YCrCb2RGB)
    raise ValueError(f"variant must be 'paper' or 'authors', got {variant!r}")


def _without_dc_exemption(highpass: np.ndarray) -> np.ndarray:
    # The authors' emphasis filter keeps only half of the DC term (0.5 + 1.5 * 0).
    out = highpass.copy()
    out[0, 0] = 0.0
    return out


def draw_cutoffs(rng: np.random.Generator, count: int, variant: str, cutoff_range: tuple[float, float]) -> np.ndarray:
    """Cutoffs for the pre-filtered copies: U(low, high) for the paper, {5, 10, ..., 95}
    for the authors' code. Returns [count] float64 in reference-frame units."""
    if variant == "authors":
        return rng.choice(np.arange(5, 100, 5), size=count).astype(np.float64)
    return rng.uniform(cutoff_range[0], cutoff_range[1], size=count)


# ---------------------------------------------------------------- batch augmentation
def color_jitter(images: torch.Tensor, generator: torch.Generator, p: float = 0.5, brightness: float = 0.2,
                 contrast: float = 0.2, saturation: float = 0.2, hue: float = 0.1) -> torch.Tensor:
    """Monodepth2's colour augmentation, one draw per sample shared by all its frames.

    images: [B,F,3,H,W] in [0,1]. Returns the same shape; samples not drawn (1 - p) pass through.
    """
    b = images.shape[0]

    def uniform(spread):
        return 1 + (torch.rand(b, generator=generator) * 2 - 1) * spread

    apply = torch.rand(b, generator=generator) < p
    bright, contr, satur = uniform(brightness), uniform(contrast), uniform(saturation)
    hue_shift = (torch.rand(b, generator=generator) * 2 - 1) * hue
    view = (b, 1, 1, 1, 1)
    out = images * bright.view(view).to(images)
    grey = (0.299 * out[:, :, 0] + 0.587 * out[:, :, 1] + 0.114 * out[:, :, 2]).unsqueeze(2)
    out = (out - grey.mean((1, 2, 3, 4), keepdim=True)) * contr.view(view).to(images) + grey.mean((1, 2, 3, 4), keepdim=True)
    grey = (0.299 * out[:, :, 0] + 0.587 * out[:, :, 1] + 0.114 * out[:, :, 2]).unsqueeze(2)
    out = grey + (out - grey) * satur.view(view).to(images)
    out = _rotate_hue(out.clamp(0, 1), hue_shift.to(images))
    return torch.where(apply.view(view).to(images.device), out.clamp(0, 1), images)


_RGB_TO_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


def _rotate_hue(images: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Rotate chroma in YIQ space by shift * 2 pi. images: [B,F,3,H,W]; shift: [B]."""
    to_yiq = _RGB_TO_YIQ.to(images)
    angle = shift * 2 * math.pi
    c, s = torch.cos(angle), torch.sin(angle)
    rot = torch.zeros(len(shift), 3, 3, dtype=images.dtype, device=images.device)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = c, -s, s, c
    matrix = torch.linalg.inv(to_yiq) @ rot @ to_yiq  # [B,3,3]
    return torch.einsum("bij,bfjhw->bfihw", matrix, images)
