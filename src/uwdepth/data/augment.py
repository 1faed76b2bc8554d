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


# The paper's F0 ~ U(0, 250) is in frequency bins of its 640x480 input: 250 of the 320 bins up to the
# Nyquist frequency of its width. Here a cutoff is that share, a fraction of the Nyquist frequency.
PAPER_CUTOFF_RANGE = (0.0, 250 / 320)


@functools.lru_cache(maxsize=16)
def _frequency_distance(height: int, width: int) -> np.ndarray:
    """Distance of each rfft2 bin to the zero frequency, each axis as a fraction of its own Nyquist
    frequency (1 at the axis's highest frequency): the same number means the same share of the
    spectrum at any frame size, along the width and the height alike. Returns [H, W//2+1]."""
    fy = np.fft.fftfreq(height) * 2
    fx = np.fft.rfftfreq(width) * 2
    dist = np.sqrt(fy[:, None] ** 2 + fx[None, :] ** 2)
    dist.setflags(write=False)
    return dist


def butterworth_highpass(height: int, width: int, cutoff, order: int = 2) -> np.ndarray:
    """H = 1 / (1 + (F0 / F)^(2n)) on the half spectrum of ``np.fft.rfft2``.

    F is the distance to the zero frequency and F0 the cutoff, both as fractions of each axis's
    Nyquist frequency (see :func:`_frequency_distance`). The DC term is kept at 1: the paper's formula is undefined there, and
    keeping it preserves the frame's mean log-luminance (its exposure).
    cutoff: a number, or [N] for N filters at once. Returns [H, W//2+1] or [N, H, W//2+1].
    """
    cutoff = np.asarray(cutoff, dtype=np.float64)
    dist = _frequency_distance(height, width)
    with np.errstate(divide="ignore", invalid="ignore"):  # F = 0 (0/0 where F0 = 0 too): the DC term, set below
        gain = 1.0 / (1.0 + (cutoff[..., None, None] / dist) ** (2 * order))
    gain[..., 0, 0] = 1.0
    return gain


def homomorphic_filter(rgb_uint8: np.ndarray, cutoff: float, order: int = 2, variant: str = "paper") -> np.ndarray:
    """Homomorphic filtering of luminance: suppress slowly varying illumination.

    rgb_uint8: [H,W,3] uint8 RGB. cutoff: F0 as a fraction of each axis's Nyquist frequency, so the
    filter removes the same share of the spectrum at any frame size (the paper's 250 at 640 wide is
    250/320 = 0.78; 0 returns the input unchanged). variant "paper": YUV, log, Butterworth high-pass,
    exp; variant "authors": YCrCb, log1p, emphasis filter 0.5 + 1.5 * high-pass, expm1
    (the authors' public code). Returns [H,W,3] uint8.
    """
    return homomorphic_filter_batch(rgb_uint8[None], np.array([cutoff]), order, variant)[0]


def homomorphic_filter_batch(frames: np.ndarray, cutoffs: np.ndarray, order: int = 2,
                             variant: str = "paper") -> np.ndarray:
    """:func:`homomorphic_filter` for N frames at once: one colour conversion and one FFT
    over the stack. frames: [N,H,W,3] uint8; cutoffs: [N]. Returns [N,H,W,3] uint8."""
    if variant not in ("paper", "authors"):
        raise ValueError(f"variant must be 'paper' or 'authors', got {variant!r}")
    n, h, w, _ = frames.shape
    cutoffs = np.asarray(cutoffs, dtype=np.float64)
    to_space, from_space = ((cv2.COLOR_RGB2YUV, cv2.COLOR_YUV2RGB) if variant == "paper"
                            else (cv2.COLOR_RGB2YCrCb, cv2.COLOR_YCrCb2RGB))
    # Colour conversion is per pixel, so the stack converts as one tall image.
    converted = cv2.cvtColor(np.ascontiguousarray(frames).reshape(n * h, w, 3), to_space).astype(np.float32)
    converted = converted.reshape(n, h, w, 3)
    luma = converted[..., 0].astype(np.float64)
    highpass = butterworth_highpass(h, w, cutoffs, order)
    if variant == "paper":
        log_y = np.log(luma / 255.0 + LOG_EPS)
        filtered = np.fft.irfft2(np.fft.rfft2(log_y) * highpass, s=(h, w))
        out_y = (np.exp(filtered) - LOG_EPS) * 255.0
    else:
        highpass[..., 0, 0] = 0.0  # the authors' emphasis filter keeps only half the DC term (0.5 + 1.5 * 0)
        filtered = np.fft.irfft2(np.fft.rfft2(np.log1p(luma)) * (0.5 + 1.5 * highpass), s=(h, w))
        out_y = np.expm1(filtered)
    converted[..., 0] = np.clip(out_y, 0, 255)
    result = cv2.cvtColor(np.round(converted).astype(np.uint8).reshape(n * h, w, 3), from_space).reshape(n, h, w, 3)
    result[cutoffs <= 0] = frames[cutoffs <= 0]  # F0 = 0 is the original image, bit for bit
    return result


AUTHORS_CUTOFFS = np.arange(5, 100, 5) / 320  # the authors' D0 choices, bins of their 640-wide input


def draw_cutoffs(rng: np.random.Generator, count: int, variant: str, cutoff_range: tuple[float, float]) -> np.ndarray:
    """Cutoffs F0 as fractions of the Nyquist frequency: U(low, high) for the paper, the authors'
    {5, 10, ..., 95} of 320 bins for their code. Returns [count] float64."""
    if variant == "authors":
        return rng.choice(AUTHORS_CUTOFFS, size=count).astype(np.float64)
    return rng.uniform(cutoff_range[0], cutoff_range[1], size=count)


def cutoff_span(variant: str, cutoff_range: tuple[float, float]) -> list[float]:
    """[lowest, highest] cutoff :func:`draw_cutoffs` can give, fractions of the Nyquist frequency."""
    low, high = (AUTHORS_CUTOFFS[0], AUTHORS_CUTOFFS[-1]) if variant == "authors" else cutoff_range
    return [round(float(low), 4), round(float(high), 4)]


# ---------------------------------------------------------------- batch augmentation
def color_jitter(images: torch.Tensor, generator: torch.Generator, p: float = 0.5, brightness: float = 0.2,
                 contrast: float = 0.2, *, saturation: float = 0.2, hue: float = 0.1) -> torch.Tensor:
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
