"""Weights on disk: Monodepth2/DiffNet's published four-file format, and resumable training state."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import torch
from torch import nn

from uwdepth.atomic import atomic_write_with
from uwdepth.errors import UwdepthError
from uwdepth.models import DepthNet, PoseNet
from uwdepth.textfiles import load_json

WEIGHT_FILES = {"encoder.pth": ("depth", "encoder"), "depth.pth": ("depth", "decoder"),
                "pose_encoder.pth": ("pose", "encoder"), "pose.pth": ("pose", "decoder")}
EXTRA_KEYS = {"height", "width", "use_stereo"}  # stored beside the weights by Monodepth2
# torchvision's ImageNet head, which Monodepth2's encoders carry unused (1000 classes x 512 features).
CLASSIFIER_KEYS = ("encoder.fc.weight", "encoder.fc.bias")
IMAGENET_CLASSES = 1000
MODEL_INFO = "model.json"
STATE_FILE = "state.pt"
# Monodepth2's defaults, for a published folder that records none.
PUBLISHED_DEPTH_RANGE = (0.1, 100.0)
# Files a DiffNet or monoUWNet folder holds beside the four networks.
IGNORED = {"adam.pth": "the optimiser's state", "recon.pth": "the authors' water-type regression head",
           "bg2r.pth": "the authors' background-to-red coefficients head"}
# What tells the published layouts apart: a key each one's encoder.pth and depth.pth always hold.
MONODEPTH2_KEYS = ("encoder.conv1.weight", "decoder.0.conv.conv.weight")
DIFFNET_KEYS = ("conv1.weight", "convs.72.conv_se.weight")


def start_folder(folder: Path, seed: int) -> Path:
    """Where the pretrain stage keeps seed's start, and a row its seed's weights: <folder>/s<seed>."""
    return Path(folder) / f"s{seed}"


def atomic_torch_save(obj, path: Path) -> None:
    """torch.save through a staging sibling and a rename: a kill never leaves half a file."""
    atomic_write_with(path, lambda tmp: torch.save(obj, tmp))


def save_weights(folder: Path, depth_net: DepthNet, pose_net: PoseNet | None, info: dict) -> None:
    """Write encoder.pth, depth.pth (and pose_encoder.pth, pose.pth) plus model.json into folder."""
    folder.mkdir(parents=True, exist_ok=True)
    nets = {"depth": depth_net, "pose": pose_net}
    for name, (net, part) in WEIGHT_FILES.items():
        if nets[net] is None:
            continue
        module = getattr(nets[net], part)
        state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}  # trained channels_last
        if part == "encoder" and getattr(module, "num_ch_enc", None) == [64, 64, 128, 256, 512]:
            # A full-width ResNet: add the (zero, unused) ImageNet head that Monodepth2's own
            # encoders expect, so the files load there with a strict load_state_dict.
            state[CLASSIFIER_KEYS[0]] = torch.zeros(IMAGENET_CLASSES, 512)
            state[CLASSIFIER_KEYS[1]] = torch.zeros(IMAGENET_CLASSES)
        if name == "encoder.pth":
            state.update(height=info["height"], width=info["width"], use_stereo=False)
        atomic_torch_save(state, folder / name)
    (folder / MODEL_INFO).write_text(json.dumps(info, indent=2))


def _load_part(module: nn.Module, path: Path) -> None:
    state = load_dict(path)
    state = {k: v for k, v in state.items() if k not in EXTRA_KEYS and k not in CLASSIFIER_KEYS}
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {', '.join(missing[:3])})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {', '.join(unexpected[:3])})")
        raise UwdepthError(f"{path}: keys do not match this architecture: {'; '.join(parts)}")
    not_tensors = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise UwdepthError(f"{path}: {len(not_tensors)} entries are not tensors (e.g. {', '.join(not_tensors[:3])})")
    wrong = [k for k, v in state.items() if tuple(v.shape) != tuple(own[k].shape)]
    if wrong:
        raise UwdepthError(f"{path}: {len(wrong)} tensors have another shape than this architecture "
                           f"(e.g. {wrong[0]}: {tuple(state[wrong[0]].shape)} vs {tuple(own[wrong[0]].shape)}); "
                           "check model.encoder, model.decoder and model.width")
    module.load_state_dict(state)


def load_weights(folder: Path, depth_net: DepthNet, pose_net: PoseNet | None = None) -> None:
    """Load published-format weights into the networks (pose files only when pose_net is given).
    Other .pth files in the folder (DiffNet's optimiser state, the authors' extra heads) are not
    read; each is named in one line on stderr."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UwdepthError(f"{folder}: checkpoint folder not found")
    nets = {"depth": depth_net, "pose": pose_net}
    for name, (net, part) in WEIGHT_FILES.items():
        if nets[net] is not None:
            _load_part(getattr(nets[net], part), folder / name)
    for path in sorted(folder.glob("*.pth")):
        if path.name not in WEIGHT_FILES:
            print(f"warning: {path}: ignored, {IGNORED.get(path.name, 'not one of the depth and pose networks')}",
                  file=sys.stderr)


def read_model_info(folder: Path) -> dict:
    """What a model folder holds: its model.json, or, for a published Monodepth2 folder without
    one, what its weight files say (see :func:`describe_published`)."""
    path = Path(folder) / MODEL_INFO
    if not path.exists() and (Path(folder) / "encoder.pth").exists():
        return describe_published(Path(folder))
    if not path.exists():
        raise UwdepthError(f"{path}: missing; is this a trained uwdepth model folder?")
    return validate_model_info(load_json(path, "model description"), str(path))


MAX_MODEL_SIDE = 4096
ENCODERS, DECODERS = ("resnet18", "resnet34", "hrnet18"), ("monodepth2", "diffnet")


def validate_model_info(info, source: str) -> dict:
    """A model description (model.json, or what a published folder's files say) checked against the
    model config's ranges: known encoder and decoder, channel widths in [0.05, 2], a positive depth
    range, and a training size in multiples of 32 up to MAX_MODEL_SIDE. Returns it unchanged."""
    def bad(problem: str) -> UwdepthError:
        return UwdepthError(f"{source}: {problem}")

    if not isinstance(info, dict):
        raise bad("a model description must be a JSON object")
    missing = [k for k in ("encoder", "decoder", "model_width", "min_depth", "max_depth", "height", "width")
               if k not in info]
    if missing:
        raise bad(f"lacks {', '.join(missing)}")
    if info["encoder"] not in ENCODERS or info["decoder"] not in DECODERS:
        raise bad(f"unknown network {str(info['encoder'])[:40]!r} + {str(info['decoder'])[:40]!r} (encoders: "
                  f"{', '.join(ENCODERS)}; decoders: {', '.join(DECODERS)})")
    for key in ("model_width", "pose_width"):
        value = info.get(key, info["model_width"])
        if not _number(value) or not 0.05 <= value <= 2.0:
            raise bad(f"{key} must be a number in [0.05, 2], got {str(value)[:40]!r}")
    low, high = info["min_depth"], info["max_depth"]
    if not (_number(low) and _number(high) and 0 < low < high):
        raise bad(f"min_depth and max_depth must be numbers with 0 < min < max, got {str(low)[:20]}, {str(high)[:20]}")
    for key in ("height", "width"):
        value = info[key]
        if (isinstance(value, bool) or not isinstance(value, int) or value % 32 or
                not 32 <= value <= MAX_MODEL_SIDE):
            raise bad(f"{key} must be a multiple of 32 in [32, {MAX_MODEL_SIDE}], got {str(value)[:40]!r}")
    return info


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def load_dict(path: Path, missing: str = "missing checkpoint file") -> dict:
    """A weights file's dict, read without running its pickled code; every problem one line."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise UwdepthError(f"{path}: {missing}") from None
    except Exception as err:  # pickle/zip errors: a corrupt or foreign file
        raise UwdepthError(f"{path}: not a loadable weights file ({type(err).__name__})") from None
    if not isinstance(state, dict):
        raise UwdepthError(f"{path}: expected a state dict, got {type(state).__name__}")
    return state


def describe_published(folder: Path) -> dict:
    """model.json's fields for a published folder without one, read from its weight files.

    Monodepth2 (encoder.pth with ``encoder.conv1.weight``): ResNet-18 or -34 from the blocks in
    layer3. DiffNet (``conv1.weight``, depth.pth with ``convs.72.*``): HRNet-18 and its decoder.
    The channel width comes from conv1, the training size from the height/width both trainers
    store in encoder.pth, and the depth range is Monodepth2's default 0.1-100 (DiffNet's too)."""
    encoder, decoder = load_dict(folder / "encoder.pth"), load_dict(folder / "depth.pth")
    if all(k in d for k, d in zip(MONODEPTH2_KEYS, (encoder, decoder))):
        kind, conv1 = "monodepth2", encoder[MONODEPTH2_KEYS[0]]
        blocks = {int(k.split(".")[2]) for k in encoder if k.startswith("encoder.layer3.")}
        networks = ("resnet34" if len(blocks) > 2 else "resnet18", "monodepth2")
    elif all(k in d for k, d in zip(DIFFNET_KEYS, (encoder, decoder))):
        kind, conv1, networks = "diffnet", encoder[DIFFNET_KEYS[0]], ("hrnet18", "diffnet")
    else:
        raise UwdepthError(f"{folder}: neither a uwdepth model folder (no {MODEL_INFO}) nor a published Monodepth2 "
                           f"or DiffNet one (encoder.pth with {MONODEPTH2_KEYS[0]} or {DIFFNET_KEYS[0]}, depth.pth "
                           "with its decoder)")
    height, width = (encoder.get(k) for k in ("height", "width"))
    if height is None or width is None:
        raise UwdepthError(f"{folder / 'encoder.pth'}: no height/width of the training images")
    if not isinstance(conv1, torch.Tensor) or conv1.ndim != 4:
        raise UwdepthError(f"{folder / 'encoder.pth'}: conv1's weight is not a 4-d weight tensor")
    pose = folder / "pose_encoder.pth"
    pose_conv1 = load_dict(pose).get(MONODEPTH2_KEYS[0]) if pose.exists() else None
    pose_width = pose_conv1.shape[0] / 64 if isinstance(pose_conv1, torch.Tensor) and pose_conv1.ndim == 4 else None
    return validate_model_info({"encoder": networks[0], "decoder": networks[1], "model_width": conv1.shape[0] / 64,
                                "pose_width": pose_width or conv1.shape[0] / 64,
                                "min_depth": PUBLISHED_DEPTH_RANGE[0], "max_depth": PUBLISHED_DEPTH_RANGE[1],
                                "height": height, "width": width, "intrinsics": None, "published": kind},
                               str(folder / "encoder.pth"))


def load_depth_model(folder: Path) -> tuple[DepthNet, dict]:
    """Rebuild the depth network described by folder/model.json and load its weights."""
    info = read_model_info(folder)
    net = DepthNet(info["encoder"], info["decoder"], width=info["model_width"])
    load_weights(folder, net)
    return net.eval(), info


def save_state(path: Path, state: dict) -> None:
    atomic_torch_save(state, path)


def load_state(path: Path) -> dict | None:
    """The training state saved by :func:`save_state`, or None if there is none."""
    if not path.exists():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise UwdepthError(f"{path}: unreadable training checkpoint ({type(err).__name__}); delete it to "
                           "start over") from None
