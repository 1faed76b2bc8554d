"""ImageNet starts from local files: torchvision's ResNet-18 and HRNet-W18's classification
checkpoint, loaded into the encoders by key name and shape. Nothing is downloaded here.

- torchvision's ``resnet18-*.pth`` holds ``conv1.weight``, ``layer1.0.conv1.weight``, ...,
  ``fc.weight``: the ResNet encoders name the same tensors under ``encoder.``. For the pose
  encoder, whose first convolution takes two stacked frames, conv1 is repeated along its input
  channels and divided by the number of frames, as Monodepth2 does.
- HRNet-W18's ImageNet checkpoint (``hrnetv2_w18_imagenet_pretrained.pth``, HRNet's
  classification code) names the encoder's tensors as :mod:`uwdepth.models.hrnet` does, plus its
  classification head (``incre_modules``, ``downsamp_modules``, ``final_layer``, ``classifier``),
  which DiffNet ignores and so does this.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from uwdepth.errors import UwdepthError
from uwdepth.models.checkpoint import load_dict

BATCH_COUNTERS = "num_batches_tracked"  # absent from older checkpoints; training counts them anew


def _read(path: Path) -> dict:
    state = load_dict(path, "ImageNet weights file not found")
    state = state.get("state_dict", state)  # some classification checkpoints wrap it
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UwdepthError(f"{path}: expected a state dict of tensors (an ImageNet classification checkpoint)")
    return state


def load_imagenet(encoder: nn.Module, path: Path, prefix: str = "", frames: int = 1) -> list[str]:
    """Load an ImageNet checkpoint into ``encoder``, whose keys are the file's with ``prefix``.

    frames: images stacked on the input channels (2 for the pose encoder): conv1's weight
    [C,3,k,k] becomes [C,3*frames,k,k], repeated and divided by frames. Every weight the encoder
    has must be in the file with its shape, or one line names the first that is not. Returns the
    file's keys the encoder does not use (the classifier head)."""
    path = Path(path)
    file_state = _read(path)
    own = encoder.state_dict()
    wanted = {key: prefix + key for key in file_state}
    state = {wanted[k]: v for k, v in file_state.items() if wanted[k] in own}
    conv1 = prefix + "conv1.weight"
    if frames > 1 and conv1 in state:
        state[conv1] = torch.cat([state[conv1]] * frames, 1) / frames
    missing = sorted(k for k in own if k not in state and not k.endswith(BATCH_COUNTERS))
    if missing:
        raise UwdepthError(f"{path}: {len(missing)} of the encoder's weights are not in this file (e.g. "
                           f"{missing[0][len(prefix):]}); is it the ImageNet checkpoint of this encoder?")
    for key, value in state.items():
        if tuple(value.shape) != tuple(own[key].shape):
            raise UwdepthError(f"{path}: {key[len(prefix):]} is {tuple(value.shape)} in this file and "
                               f"{tuple(own[key].shape)} in the encoder; ImageNet weights need model.width 1")
    encoder.load_state_dict(state, strict=False)
    return sorted(k for k in file_state if wanted[k] not in own)
