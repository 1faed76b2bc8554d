"""Where the networks run, and in what precision: resolved once, at a stage's door, and recorded.

CUDA reads CUDA_VISIBLE_DEVICES once, when it initialises, so :func:`claim_compute` claims a queued
experiment's GPU first (uwdepth.gpus) and only then asks torch anything about CUDA.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import torch

from uwdepth.config import TrainConfig
from uwdepth.errors import ConfigError, UwdepthError
from uwdepth.gpus import claim_gpu

# The autocast type of each precision (fp32: no autocast).
AUTOCAST = {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": None}


def select_device(choice: str) -> torch.device:
    """train.device as a device: auto is CUDA where torch sees a GPU, else the CPU."""
    if choice == "cuda" and not torch.cuda.is_available():
        raise UwdepthError("train.device is 'cuda' but no CUDA device is available")
    if choice == "auto":
        choice = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(choice)


def has_native_bf16(device: torch.device) -> bool:
    """Whether every card this process sees computes bf16 in hardware (compute capability 8.0, Ampere,
    and later: seeds side by side may land on any of them); older cards (V100, T4, RTX 20xx) lack it
    and emulate it slowly, if at all."""
    if device.type != "cuda":
        return False
    return min(torch.cuda.get_device_capability(k)[0] for k in range(max(1, torch.cuda.device_count()))) >= 8


def resolve_precision(choice: str, device: torch.device) -> str:
    """train.precision for this device: auto is bf16 on a card that has it, fp16 (with a gradient
    scaler) on an older card, fp32 on the CPU. A choice the device cannot honour is refused."""
    if device.type != "cuda":
        if choice not in ("auto", "fp32"):
            raise ConfigError(f"params.yaml: train.precision = {choice} is for CUDA GPUs; on the CPU the step runs "
                              "in fp32 (train.precision: auto or fp32)")
        return "fp32"
    if choice == "auto":
        return "bf16" if has_native_bf16(device) else "fp16"
    if choice == "bf16" and not has_native_bf16(device):
        raise ConfigError(f"params.yaml: train.precision = bf16, but {torch.cuda.get_device_name(device)} has no bf16 "
                          "(compute capability below 8.0); use fp16 or auto")
    return choice


@dataclass(frozen=True)
class Compute:
    """A stage's resolved device and precision."""

    device: torch.device
    precision: str

    def applied_to(self, train: TrainConfig) -> TrainConfig:
        """train with its device and precision resolved, as every run of the stage gets them."""
        return dataclasses.replace(train, device=self.device.type, precision=self.precision)

    def describe(self) -> dict:
        """What a summary records: the device, the card where it is one, and the precision."""
        card = torch.cuda.get_device_name(self.device) if self.device.type == "cuda" else None
        return {"device": self.device.type, "card": card, "precision": self.precision}


def claim_compute(device_choice: str, precision_choice: str = "auto", gpu_locks: str | None = None) -> Compute:
    """The device and precision a stage runs with: a GPU of its own claimed first where gpu_locks
    names a lock folder, then train.device and train.precision resolved (CUDA initialises here)."""
    os.environ.setdefault("CUDA_DEVICE_ORDER", "PCI_BUS_ID")  # CUDA's indices as nvidia-smi numbers the cards
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # cuBLAS's deterministic mode, read when it starts
    claim_gpu(gpu_locks)
    device = select_device(device_choice)
    return Compute(device, resolve_precision(precision_choice, device))


def make_deterministic(device: torch.device, precision: str = "fp32") -> None:
    """Ask CUDA for its deterministic kernels (cuDNN's fixed algorithms, cuBLAS's fixed workspace).
    Where none exists (the backward of grid_sample, bilinear upsampling and reflection padding adds
    with atomics), torch keeps the fast one; docs/gpus.md says what that leaves of "the same seed,
    the same weights". Matrix products (the warp's camera geometry among them) never run in TF32;
    convolutions may where the precision is not fp32 (the networks run in bf16 or fp16 there anyway)."""
    if device.type != "cuda":
        return
    torch.backends.cudnn.benchmark = False
    torch.backends.cudnn.deterministic = True
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = precision != "fp32"
    import warnings

    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.utils.deterministic.fill_uninitialized_memory = False  # deterministic mode would NaN-fill every empty()
    # warn_only warns at every call of an op without a deterministic kernel; docs/gpus.md names them
    warnings.filterwarnings("ignore", message=r".*does not have a deterministic implementation.*")
