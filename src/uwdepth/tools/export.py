"""TorchScript and ONNX export of a trained depth network, checked against PyTorch."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from uwdepth.errors import UwdepthError
from uwdepth.models import checkpoint as ckpt


class DisparityOnly(torch.nn.Module):
    """Wraps a DepthNet so the exported graph returns the scale-0 disparity [B,1,H,W] alone."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        return self.net(img)[("disp", 0)]


def export_model(folder: Path, out: Path, height: int | None = None, width: int | None = None,
                 tolerance: float = 1e-4) -> dict:
    """Write depth.pt (TorchScript) and depth.onnx (with model.json) into out; report the max
    abs difference of each against PyTorch on a batch and ONNX Runtime's frames/s at batch 1."""
    net, info = ckpt.load_depth_model(folder)
    height, width = height or info["height"], width or info["width"]
    if height % 32 or width % 32:
        raise UwdepthError(f"export size {width}x{height}: both must be multiples of 32")
    out.mkdir(parents=True, exist_ok=True)
    wrapped = DisparityOnly(net).eval()
    example = torch.rand(2, 3, height, width, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        reference = wrapped(example)
        scripted = torch.jit.trace(wrapped, example[:1])
        scripted.save(str(out / "depth.pt"))
        ts_diff = float((torch.jit.load(str(out / "depth.pt"))(example) - reference).abs().max())
    onnx_path = out / "depth.onnx"
    torch.onnx.export(wrapped, (example[:1],), str(onnx_path), input_names=["image"], output_names=["disp"],
                      dynamic_axes={"image": {0: "batch"}, "disp": {0: "batch"}}, opset_version=17, dynamo=False)
    import onnxruntime as ort

    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    onnx_out = session.run(None, {"image": example.numpy()})[0]
    onnx_diff = float(np.abs(onnx_out - reference.numpy()).max())
    frame = example[:1].numpy()
    session.run(None, {"image": frame})
    runs, start = 0, time.perf_counter()
    while time.perf_counter() - start < 1.0:
        session.run(None, {"image": frame})
        runs += 1
    fps = runs / (time.perf_counter() - start)
    (out / ckpt.MODEL_INFO).write_text(json.dumps(info, indent=2))  # published folders have none of their own
    report = {"torchscript_max_abs_diff": ts_diff, "onnx_max_abs_diff": onnx_diff,
              "onnxruntime_frames_per_s": round(fps, 1), "height": height, "width": width}
    if max(ts_diff, onnx_diff) > tolerance:
        raise UwdepthError(f"exported model differs from PyTorch by {max(ts_diff, onnx_diff):.2e} "
                           f"(tolerance {tolerance:.0e})")
    (out / "export.json").write_text(json.dumps(report, indent=2))
    return report
