"""`make bench`: training, data and inference speed of the project's code, side by side.

Each comparison runs both sides in this one process, alternating, so machine drift
cancels; the figures land in reports/bench.json and reports/bench.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from uwdepth.config import AugmentConfig, ModelConfig
from uwdepth.data import augment
from uwdepth.method.geometry import pose_from_parameters
from uwdepth.method.losses import LossWeights, smoothness_loss
from uwdepth.method.train import Batcher, training_losses
from uwdepth.models import disp_to_depth
from uwdepth.models.build import build_networks


# ---------------------------------------------------------------- the eager reference
def _reference_ssim(x, y):
    """Monodepth2's SSIM: five separate pools."""
    pad = torch.nn.ReflectionPad2d(1)
    pool = torch.nn.AvgPool2d(3, 1)
    x, y = pad(x), pad(y)
    mx, my = pool(x), pool(y)
    sx, sy, sxy = pool(x * x) - mx**2, pool(y * y) - my**2, pool(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return torch.clamp((1 - (2 * mx * my + c1) * (2 * sxy + c2) / ((mx**2 + my**2 + c1) * (sx + sy + c2))) / 2, 0, 1)


def _reference_photometric(pred, target, alpha):
    l1 = (target - pred).abs().mean(1, True)
    return alpha * l1 + (1 - alpha) * _reference_ssim(pred, target).mean(1, True)


def _reference_lvw(img, kernel, normalize):
    pad = kernel // 2
    padded = F.pad(img, (pad, pad, pad, pad), mode="reflect")
    mean = F.avg_pool2d(padded, kernel, 1)
    var = (F.avg_pool2d(padded * padded, kernel, 1) - mean**2).clamp_min(0).mean(1, True)
    if normalize == "batch":
        return (var - var.min()) / (var.max() - var.min()).clamp_min(1e-12)
    flat = var.flatten(1)
    lo, hi = flat.min(1).values.view(-1, 1, 1, 1), flat.max(1).values.view(-1, 1, 1, 1)
    return (var - lo) / (hi - lo).clamp_min(1e-12)


def _reference_backproject(depth, inv_K):
    b, _, h, w = depth.shape  # the pixel grid is rebuilt on every call
    kw = {"dtype": depth.dtype, "device": depth.device}
    ys, xs = torch.meshgrid(torch.arange(h, **kw), torch.arange(w, **kw), indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(h * w, **kw)]).unsqueeze(0).repeat(b, 1, 1)
    cam = inv_K[:, :3, :3] @ pix * depth.view(b, 1, -1)
    return torch.cat([cam, torch.ones(b, 1, h * w, **kw)], 1)


def _reference_project(points, K, T, h, w):
    P = (K @ T)[:, :3, :]
    cam = P @ points
    pix = cam[:, :2] / (cam[:, 2:3] + 1e-7)
    pix = pix.view(-1, 2, h, w).permute(0, 2, 3, 1)
    pix = pix.clone()
    pix[..., 0] /= w - 1
    pix[..., 1] /= h - 1
    return (pix - 0.5) * 2


def reference_losses(depth_net, pose_net, batch, weights: LossWeights, model: ModelConfig, frame_ids, noise):
    """The same loss as :func:`uwdepth.train.training_losses`, written the plain way:
    a loop over scales and sources, one pose-net call per source, separate SSIM pools."""
    inputs, targets = batch["inputs"], batch["targets"]
    B, _, _, H, W = inputs.shape
    outputs = depth_net(inputs[:, 0])
    poses = []
    for j, fid in enumerate(frame_ids[1:], start=1):
        pair = torch.cat([inputs[:, j], inputs[:, 0]], 1) if fid < 0 else torch.cat([inputs[:, 0], inputs[:, j]], 1)
        axis, trans = pose_net(pair)
        poses.append(pose_from_parameters(axis, trans, invert=fid < 0))
    target = targets[:, 0]
    reproj_total, smooth_total = 0.0, 0.0
    for s in range(4):
        disp = outputs[("disp", s)]
        up = F.interpolate(disp, (H, W), mode="bilinear", align_corners=False)
        _, depth = disp_to_depth(up, model.min_depth, model.max_depth)
        reprojections = []
        for j, T in enumerate(poses, start=1):
            grid = _reference_project(_reference_backproject(depth, batch["inv_K"]), batch["K"], T, H, W)
            warped = F.grid_sample(targets[:, j], grid, padding_mode="border", align_corners=True)
            reprojections.append(_reference_photometric(warped, target, weights.alpha))
        reprojection = torch.cat(reprojections, 1)
        identity = torch.cat([_reference_photometric(targets[:, j], target, weights.alpha)
                              for j in range(1, len(frame_ids))], 1) + noise[:, :, 0].transpose(0, 1)
        if weights.lvw:
            lvw = _reference_lvw(target, weights.lvw_kernel, weights.lvw_normalize)
            reprojection = reprojection * lvw
            identity = identity * lvw if weights.lvw_identity else identity
        reproj_total = reproj_total + torch.cat([identity, reprojection], 1).min(1).values.mean()
        colour = F.interpolate(target, size=disp.shape[-2:], mode="area") if s else target
        smooth_total = smooth_total + weights.smoothness * smoothness_loss(disp, colour) / 2**s
    total = (reproj_total + smooth_total) / 4
    if weights.corr:
        from uwdepth.method.losses import correlation_loss

        _, depth0 = disp_to_depth(outputs[("disp", 0)], model.min_depth, model.max_depth)
        total = total + weights.corr_weight * correlation_loss(depth0, batch["prior"], weights.corr_reduce)
    return total


# ---------------------------------------------------------------- measurements
def _synthetic_batch(batch_size, height, width, seed=0):
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(batch_size, 3, 3, height, width, generator=g)
    K = torch.eye(4).repeat(batch_size, 1, 1)
    K[:, 0, 0] = K[:, 1, 1] = 1.2 * width
    K[:, 0, 2], K[:, 1, 2] = width / 2, height / 2
    return {"inputs": frames, "targets": frames, "prior": torch.rand(batch_size, 1, height, width, generator=g),
            "K": K, "inv_K": torch.linalg.inv(K)}


def _alternate(fns: dict, rounds: int, warmup: int = 2) -> dict[str, float]:
    """Median seconds per call of each function, calls interleaved round by round."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {k: float(np.median(v)) for k, v in times.items()}


def bench_training(model: ModelConfig, height: int, width: int, batch_size: int, rounds: int,
                   probe: str | None = None) -> dict:
    weights = LossWeights(lvw=True, corr=True)
    frame_ids = (0, -1, 1)
    from uwdepth.device import select_device

    device = select_device("auto")
    bf16 = device.type == "cuda"  # the pipeline's autocast on GPU
    torch.manual_seed(0)
    nets = build_networks(model)
    nets.depth.to(device)
    nets.pose.to(device)
    batch = {k: v.to(device) for k, v in _synthetic_batch(batch_size, height, width).items()}
    noise = (torch.randn(2, batch_size, 1, height, width, generator=torch.Generator().manual_seed(1)) * 1e-5).to(device)
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    def project_step():
        gen = torch.Generator().manual_seed(1)
        loss = training_losses(nets.depth, nets.pose, batch, weights, model, frame_ids, gen, autocast=bf16)["loss"]
        loss.backward()
        for p in params:
            p.grad = None
        sync()
        return loss

    def reference_step():
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = reference_losses(nets.depth, nets.pose, batch, weights, model, frame_ids, noise)
        loss.float().backward()
        for p in params:
            p.grad = None
        sync()
        return loss

    with torch.no_grad():
        gen = torch.Generator().manual_seed(1)
        ours = float(training_losses(nets.depth, nets.pose, batch, weights, model, frame_ids, gen)["loss"])
        ref = float(reference_losses(nets.depth, nets.pose, batch, weights, model, frame_ids, noise))
    if probe is not None:  # a child process measuring one side's peak memory
        for _ in range(3):
            (project_step if probe == "project" else reference_step)()
        return {"peak_rss_mb": _peak_rss_mb()}
    seconds = _alternate({"project": project_step, "reference": reference_step}, rounds)
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        project_step()
    flops = counter.get_total_flops()
    profile = _profile(project_step)
    return {"device": str(device), "bf16_autocast": bf16, "height": height, "width": width, "batch": batch_size,
            "encoder": model.encoder,
            "decoder": model.decoder, "width_multiplier": model.width,
            "project_frames_per_s": batch_size / seconds["project"],
            "reference_frames_per_s": batch_size / seconds["reference"],
            "speedup": seconds["reference"] / seconds["project"],
            "loss_project": ours, "loss_reference": ref, "loss_abs_diff": abs(ours - ref),
            "gflops_per_step": flops / 1e9, "achieved_gflop_s": flops / 1e9 / seconds["project"],
            "profile": profile}


# The paper's training set: FLSea canyons minus each scene's last 200 frames (test 150 + val 50), Horse Canyon whole.
FLSEA_TRAIN_FRAMES = 2751 + 2651 + 932 + 2444
PAPER_EPOCHS = 20  # Monodepth2's default schedule, which the authors' fork keeps
GPU_SUSTAINED_TFLOP_S = (25, 100)  # assumed rates for the GPU projection (no GPU here to measure one)
MEMORY_LIMIT_GB = 22  # a probe stops at this address-space limit instead of swapping a 24 GiB machine


def paper_size_step(height: int = 480, width: int = 640, batches=(8, 4, 2, 1), limit_gb: float = MEMORY_LIMIT_GB) -> dict:
    """Forward and backward of the paper configuration (HRNet-18 + DiffNet decoder, full width) at its
    640x480 input: the largest batch of `batches` whose step fits under limit_gb, each tried in a
    fresh process. Returns seconds per step, peak RSS and the batches that did not fit."""
    refused = []
    for batch in batches:
        result = subprocess.run([sys.executable, "-m", "uwdepth.tools.bench", "--paper-probe", str(height), str(width),
                                 str(batch), str(limit_gb)], capture_output=True, text=True, timeout=3600)
        if result.returncode == 0:
            probe = json.loads(result.stdout.strip().splitlines()[-1])
            return {**probe, "batch": batch, "did_not_fit": refused, "limit_gb": limit_gb}
        refused.append(batch)
    return {"batch": None, "did_not_fit": refused, "limit_gb": limit_gb}


def _paper_probe(height: int, width: int, batch: int, limit_gb: float) -> dict:
    """One child's measurement: two timed steps after one warm-up, under an address-space limit."""
    resource.setrlimit(resource.RLIMIT_AS, (int(limit_gb * 2**30), resource.RLIM_INFINITY))
    model = ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0)
    nets = build_networks(model)
    data = _synthetic_batch(batch, height, width)
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())
    times = []
    for k in range(3):
        start = time.perf_counter()
        loss = training_losses(nets.depth, nets.pose, data, LossWeights(lvw=True, corr=True), model, (0, -1, 1),
                               torch.Generator().manual_seed(k))["loss"]
        loss.backward()
        for p in params:
            p.grad = None
        times.append(time.perf_counter() - start)
    step = float(np.median(times[1:]))
    return {"seconds_per_step": step, "frames_per_s": batch / step, "peak_rss_mb": _peak_rss_mb(),
            "height": height, "width": width}


def projection(frames_per_s: float, frames: int = FLSEA_TRAIN_FRAMES, epochs: int = PAPER_EPOCHS) -> dict:
    """Hours for the paper's full FLSea training at a measured training speed."""
    return {"frames": frames, "epochs": epochs, "hours": frames * epochs / frames_per_s / 3600}


def _peak_rss_mb() -> float:
    """This process's peak resident memory. VmHWM, unlike ru_maxrss, is not inherited across fork+exec."""
    try:
        line = next(l for l in Path("/proc/self/status").read_text().splitlines() if l.startswith("VmHWM:"))
        return int(line.split()[1]) / 1024
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def peak_rss_per_side(config: str, height: int, width: int, batch_size: int) -> dict[str, float]:
    """Peak RSS (MB) of 3 training steps of each side, each in a fresh process (peak memory
    cannot be told apart inside one process)."""
    out = {}
    for side in ("project", "reference"):
        result = subprocess.run([sys.executable, "-m", "uwdepth.tools.bench", "--rss-probe", side, "--probe-config", config,
                                 "--probe-size", str(height), str(width), str(batch_size)],
                                capture_output=True, text=True, timeout=600)
        out[side] = json.loads(result.stdout.strip().splitlines()[-1])["peak_rss_mb"] if result.returncode == 0 else None
    return out


def _profile(step, rows: int = 8) -> list[dict]:
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) or 1
    return [{"op": e.key, "share_%": round(100 * e.self_cpu_time_total / total, 1)} for e in events[:rows]]


def matmul_gflops(n: int = 1024, seconds: float = 1.5) -> float:
    a, b = torch.rand(n, n), torch.rand(n, n)
    a @ b
    runs, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        runs += 1
    return 2 * n**3 * runs / (time.perf_counter() - start) / 1e9


def straightforward_homomorphic(rgb: np.ndarray, cutoff: float, order: int = 2) -> np.ndarray:
    """The filter as the authors' code computes it: full complex float64 FFT of each frame
    with fftshift, the filter rebuilt on every call (same maths as augment.homomorphic_filter)."""
    import cv2

    yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV).astype(np.float64)
    log_y = np.log(yuv[..., 0] / 255.0 + augment.LOG_EPS)
    h, w = log_y.shape
    v, u = np.meshgrid(np.arange(h) - h // 2, np.arange(w) - w // 2, indexing="ij")
    dist = np.sqrt(u**2 + v**2)
    with np.errstate(divide="ignore"):
        H = 1.0 / (1.0 + (cutoff / dist) ** (2 * order))
    H[h // 2, w // 2] = 1.0
    spectrum = np.fft.fftshift(np.fft.fft2(log_y))
    filtered = np.real(np.fft.ifft2(np.fft.ifftshift(spectrum * H)))
    yuv[..., 0] = np.clip((np.exp(filtered) - augment.LOG_EPS) * 255.0, 0, 255)
    return cv2.cvtColor(np.round(yuv).astype(np.uint8), cv2.COLOR_YUV2RGB)


def bench_data(height: int, width: int, batch_size: int, rounds: int) -> dict:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (600, height, width, 3), dtype=np.uint8)
    cutoff = 120 * width / 968
    fast = augment.homomorphic_filter(frames[0], cutoff)
    slow = straightforward_homomorphic(frames[0], cutoff)
    max_diff = int(np.abs(fast.astype(int) - slow.astype(int)).max())
    chunk = 64  # as the preprocess stage calls it
    cutoffs = np.full(chunk, cutoff)
    batched = augment.homomorphic_filter_batch(frames[:chunk], cutoffs)
    max_diff = max(max_diff, max(int(np.abs(batched[i].astype(int) - straightforward_homomorphic(frames[i], cutoff)
                                            .astype(int)).max()) for i in range(chunk)))
    per_frame = _alternate({"project": lambda: augment.homomorphic_filter_batch(frames[:chunk], cutoffs),
                            "straightforward": lambda: [straightforward_homomorphic(f, cutoff) for f in frames[:chunk]]},
                           max(2, rounds // 2))
    seconds = {k: v / chunk for k, v in per_frame.items()}

    from uwdepth.data.cache import SplitCache

    ids = [f"s/{i:05d}" for i in range(len(frames))]
    split = SplitCache(ids=ids, frames=frames, prior=np.zeros(frames.shape[:3], np.float16),
                       scene=np.zeros(len(frames), np.int16), twin=None,
                       homomorphic=np.stack([frames, frames]))
    cfg = AugmentConfig()
    batcher = Batcher(split, {0: np.array([[100, 0, width / 2], [0, 100, height / 2], [0, 0, 1]])}, (0, -1, 1), cfg)
    step = iter(range(10**9))
    loader = _alternate({"loader": lambda: batcher.batch(next(step), batch_size, 0)}, rounds * 5)["loader"]
    return {"homomorphic_project_frames_per_s": 1 / seconds["project"],
            "homomorphic_straightforward_frames_per_s": 1 / seconds["straightforward"],
            "homomorphic_speedup": seconds["straightforward"] / seconds["project"],
            "homomorphic_max_abs_diff_uint8": max_diff, "loader_frames_per_s": batch_size / loader}


def bench_inference(model: ModelConfig, height: int, width: int, rounds: int, workdir: Path) -> dict:
    from uwdepth.models.build import model_info
    from uwdepth.models.checkpoint import save_weights
    from uwdepth.tools.export import export_model

    torch.manual_seed(0)
    nets = build_networks(model)
    folder = workdir / "model"
    save_weights(folder, nets.depth, None, model_info(model, height, width))
    export_model(folder, workdir / "export")
    import onnxruntime as ort

    session = ort.InferenceSession(str(workdir / "export" / "depth.onnx"), providers=["CPUExecutionProvider"])
    net = nets.depth.eval()
    out = {}
    for b in (1, 8):
        x = torch.rand(b, 3, height, width)
        xn = x.numpy()

        def eager():
            with torch.no_grad():
                net(x)

        seconds = _alternate({"eager": eager, "onnx": lambda: session.run(None, {"image": xn})}, rounds * 3)
        out[f"batch{b}"] = {"eager_frames_per_s": b / seconds["eager"], "onnx_frames_per_s": b / seconds["onnx"]}
    return out


def bench_dvc(repo: Path) -> dict:
    """No-op `dvc repro` wall time, and `dvc repro` after touching only the report params."""
    if not (repo / "dvc.lock").exists() or not (repo / "data" / "cache").exists():
        # On a fresh clone `dvc repro` would run the whole pipeline, not measure a no-op.
        return {"note": "no pipeline outputs here: run `make repro` first to measure DVC's overhead"}
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}

    def timed(args):
        start = time.perf_counter()
        result = subprocess.run(args, cwd=repo, capture_output=True, text=True, env=env)
        return time.perf_counter() - start, result

    noop, result = timed(["dvc", "repro"])
    up_to_date = "up to date" in result.stdout
    params = repo / "params.yaml"
    original = params.read_text()
    marker = "  preview_frames: "
    if marker not in original:
        return {"noop_repro_s": noop, "noop_was_up_to_date": up_to_date}
    line = next(l for l in original.splitlines() if l.startswith(marker))
    try:
        params.write_text(original.replace(line, f"{marker}{int(line.split(':')[1].split('#')[0]) + 1}"))
        touched, result = timed(["dvc", "repro"])
        reran = [l.split("'")[1] for l in result.stdout.splitlines() if l.startswith("Running stage")]
    finally:
        params.write_text(original)
    timed(["dvc", "repro"])  # put the report back as the committed params make it
    return {"noop_repro_s": noop, "noop_was_up_to_date": up_to_date, "report_params_repro_s": touched,
            "report_params_reran": reran}


def timed_repro(workdir: Path, force: bool = False) -> dict:
    """Run `dvc repro` in workdir, timing each stage from the "Running stage" lines."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "TQDM_DISABLE": "1",
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", "PYTHONPATH": str(workdir / "src")}
    start = time.perf_counter()
    proc = subprocess.Popen(["dvc", "repro", *(["--force"] if force else [])], cwd=workdir, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    stages, current, began = {}, None, start
    for line in proc.stdout:
        print(line, end="", flush=True)
        if line.startswith("Running stage"):
            now = time.perf_counter()
            if current:
                stages[current] = now - began
            current, began = line.split("'")[1], now
    proc.wait()
    end = time.perf_counter()
    if current:
        stages[current] = end - began
    if proc.returncode:
        raise SystemExit(f"dvc repro failed (exit {proc.returncode})")
    return {"total_s": end - start, "stages": stages}


PIPELINE_OUTPUTS = ("data/raw", "data/splits", "data/cache", "data/models", "data/eval", "data/checkpoints")


def bench_end_to_end(repo: Path, out: Path, in_place: bool = False) -> dict:
    """Time the default pipeline from a clean data/: in a fresh clone, or here (in_place,
    which also leaves this checkout's outputs up to date)."""
    import datetime
    import shutil
    import tempfile

    if in_place:
        for path in PIPELINE_OUTPUTS:
            shutil.rmtree(repo / path, ignore_errors=True)
        # forced, so that no stage is restored from DVC's run cache instead of being timed
        result = timed_repro(repo, force=True)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            clone = Path(tmp) / "clone"
            subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
            result = timed_repro(clone, force=True)
    result.update(when=datetime.date.today().isoformat(), machine=machine())
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_e2e.json").write_text(json.dumps(result, indent=2))
    return result


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    info = {"cores": os.cpu_count(), "cpu": cpu, "torch": torch.__version__, "threads": torch.get_num_threads()}
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="reports")
    parser.add_argument("--tiny", action="store_true", help="a seconds-long run that only checks the benchmark works")
    parser.add_argument("--end-to-end", action="store_true",
                        help="time the whole default pipeline in a fresh clone (about 40 minutes on 2 cores)")
    parser.add_argument("--rss-probe", choices=["project", "reference"], help=argparse.SUPPRESS)
    parser.add_argument("--probe-config", choices=["default", "paper"], default="default", help=argparse.SUPPRESS)
    parser.add_argument("--probe-size", type=int, nargs=3, default=(64, 96, 8), help=argparse.SUPPRESS)
    parser.add_argument("--in-place", action="store_true",
                        help="with --end-to-end: clear this checkout's data/ outputs and run here instead")
    parser.add_argument("--paper-size", action="store_true",
                        help="also time the paper configuration at 640x480 (several minutes on 2 cores)")
    parser.add_argument("--paper-probe", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.paper_probe:
        h, w, b, limit = args.paper_probe
        print(json.dumps(_paper_probe(int(h), int(w), int(b), float(limit))))
        return 0
    if args.end_to_end:
        result = bench_end_to_end(Path.cwd(), out, in_place=args.in_place)
        print(f"end to end: {result['total_s'] / 60:.1f} min")
        return 0
    rounds = 2 if args.tiny else 8
    import tempfile

    default = ModelConfig()
    paper = ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0)
    if args.rss_probe:
        h, w, b = args.probe_size
        model = paper if args.probe_config == "paper" else default
        print(json.dumps(bench_training(model, h, w, b, 1, probe=args.rss_probe)))
        return 0
    size, paper_size = ((32, 64), (32, 64)) if args.tiny else ((64, 96), (96, 128))
    results = {"machine": machine(), "matmul_gflop_s": matmul_gflops(256 if args.tiny else 1024,
                                                                      0.2 if args.tiny else 1.5)}
    results["train_default"] = bench_training(default, *size, 8, rounds)
    results["train_paper"] = bench_training(paper, *paper_size, 2 if args.tiny else 8, max(2, rounds // 4))
    results["train_default"]["peak_rss_mb"] = peak_rss_per_side("default", *size, 8)
    results["train_paper"]["peak_rss_mb"] = peak_rss_per_side("paper", *paper_size, 2 if args.tiny else 8)
    results["data"] = bench_data(*size, 8, rounds)
    results["data"]["loader_vs_training"] = (results["data"]["loader_frames_per_s"]
                                             / results["train_default"]["project_frames_per_s"])
    with tempfile.TemporaryDirectory() as tmp:
        results["inference"] = bench_inference(default, *size, rounds, Path(tmp))
    results["dvc"] = bench_dvc(Path.cwd()) if not args.tiny else {"note": "skipped in --tiny"}
    previous = json.loads((out / "bench.json").read_text()) if (out / "bench.json").exists() else {}
    if args.paper_size:
        results["paper_640x480"] = paper_size_step(*((64, 96) if args.tiny else (480, 640)))
    elif "paper_640x480" in previous:  # an earlier, slower measurement stays until re-measured
        results["paper_640x480"] = previous["paper_640x480"]
    if not torch.cuda.is_available():
        results["gpu"] = {"note": "no GPU on this machine; on one, the same command reports frames/s with bf16 autocast"}
    e2e = out / "bench_e2e.json"
    results["end_to_end"] = json.loads(e2e.read_text()) if e2e.exists() else {"note": "not measured"}
    results["peak_rss_mb"] = _peak_rss_mb()
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(results, indent=2))
    (out / "bench.md").write_text(bench_markdown(results))
    print((out / "bench.md").read_text())
    return 0


def _mb(value) -> str:
    return "n/a" if value is None else f"{value:.0f} MB"


def _target(value: float, target: float, higher=True) -> str:
    met = value >= target if higher else value <= target
    return f"{'met' if met else 'NOT met'} (target {'>=' if higher else '<='} {target:g})"


def bench_markdown(r: dict) -> str:
    m = r["machine"]
    td, tp, d = r["train_default"], r["train_paper"], r["data"]
    lines = ["# Benchmark", "", f"Machine: {m['cores']} cores, {m['cpu']}, torch {m['torch']}, "
             f"{m['threads']} threads" + (f", GPU {m['gpu']}" if "gpu" in m else ", no GPU") + ".", "",
             "| what | measured | target |", "|---|---|---|"]
    for label, t in (("default", td), ("paper config", tp)):
        lines.append(f"| training step, {label} ({t['encoder']}+{t['decoder']} x{t['width_multiplier']}, "
                     f"{t['width']}x{t['height']}, batch {t['batch']}) | {t['project_frames_per_s']:.1f} frames/s vs "
                     f"{t['reference_frames_per_s']:.1f} eager reference = **{t['speedup']:.2f}x**; loss diff "
                     f"{t['loss_abs_diff']:.1e}; peak RSS {_mb(t['peak_rss_mb']['project'])} vs "
                     f"{_mb(t['peak_rss_mb']['reference'])} | " + (_target(t["speedup"], 1.5) if label == "default" else "-") + " |")
        lines.append(f"| achieved compute, {label} | {t['achieved_gflop_s']:.1f} GFLOP/s = "
                     f"{100 * t['achieved_gflop_s'] / r['matmul_gflop_s']:.1f}% of dense matmul "
                     f"({r['matmul_gflop_s']:.1f} GFLOP/s) | - |")
    lines.append(f"| loader from the cache | {d['loader_frames_per_s']:.0f} frames/s = "
                 f"{d['loader_vs_training']:.0f}x the training step | {_target(d['loader_vs_training'], 10)} |")
    lines.append(f"| homomorphic filter | {d['homomorphic_project_frames_per_s']:.0f} vs "
                 f"{d['homomorphic_straightforward_frames_per_s']:.0f} frames/s straightforward = "
                 f"**{d['homomorphic_speedup']:.1f}x**; max diff {d['homomorphic_max_abs_diff_uint8']} (uint8 levels) | "
                 f"{_target(d['homomorphic_speedup'], 5)} |")
    for b, v in r["inference"].items():
        lines.append(f"| inference {b}, default model | eager {v['eager_frames_per_s']:.0f} frames/s, "
                     f"ONNX Runtime {v['onnx_frames_per_s']:.0f} frames/s | "
                     + (_target(v['eager_frames_per_s'], 30) if b == "batch1" else "-") + " |")
    dv = r["dvc"]
    if "note" in dv:
        lines.append(f"| `dvc repro` overhead | not measured: {dv['note']} | - |")
    if "noop_repro_s" in dv:
        lines.append(f"| no-op `dvc repro` | {dv['noop_repro_s']:.2f} s | {_target(dv['noop_repro_s'], 2, False)} |")
    if "report_params_repro_s" in dv:
        lines.append(f"| `dvc repro` after touching only `report` params | {dv['report_params_repro_s']:.1f} s, re-ran "
                     f"{', '.join(dv['report_params_reran']) or 'nothing'} | - |")
    e2e = r["end_to_end"]
    if "total_s" in e2e:
        lines.append(f"| end to end `dvc repro` from a clean data/ | {e2e['total_s'] / 60:.1f} min "
                     f"(measured {e2e.get('when', '?')}) | {_target(e2e['total_s'] / 60, 60, False)} |")
    pp = r.get("paper_640x480")
    if pp and pp.get("batch"):
        cpu_hours = projection(pp["frames_per_s"])["hours"]
        lines.append(f"| paper configuration at {pp['width']}x{pp['height']} (HRNet-18 + DiffNet x1.0), batch {pp['batch']}"
                     + (f" ({', '.join(map(str, pp['did_not_fit']))} did not fit in {pp['limit_gb']} GB)" if pp["did_not_fit"]
                        else "") + f" | {pp['seconds_per_step']:.1f} s per step, {pp['frames_per_s']:.2f} frames/s, peak RSS "
                     f"{_mb(pp['peak_rss_mb'])}; the paper's FLSea training ({FLSEA_TRAIN_FRAMES} frames x {PAPER_EPOCHS} "
                     f"epochs) would take **{cpu_hours:.0f} hours** here | - |")
        tp = r["train_paper"]
        step_tflop = tp["gflops_per_step"] / 1e3 * (pp["width"] * pp["height"]) / (tp["width"] * tp["height"]) \
            * pp["batch"] / tp["batch"]
        steps = FLSEA_TRAIN_FRAMES * PAPER_EPOCHS / pp["batch"]
        hours = {rate: steps * step_tflop / rate / 3600 for rate in GPU_SUSTAINED_TFLOP_S}
        lines.append(f"| paper configuration on a GPU: a projection, not a measurement | {step_tflop:.2f} TFLOP per step "
                     f"(counted at {tp['width']}x{tp['height']}, scaled by pixels); at an assumed sustained "
                     + " or ".join(f"{rate} TFLOP/s {h:.1f} h" for rate, h in hours.items())
                     + " for the FLSea training; a lower bound, since memory-bound ops (warping, pooling, loading) "
                       "are not counted | - |")
    elif pp:
        lines.append(f"| paper configuration at 640x480 | no batch of {pp['did_not_fit']} fit in {pp['limit_gb']} GB | - |")
    if "gpu" in r:
        lines += ["", f"GPU: {r['gpu']['note']}."]
    lines += ["", f"Peak RSS of the benchmark process: {r['peak_rss_mb']:.0f} MB.", "",
              "Where a default training step spends its CPU time (self time, top ops):", "",
              "| op | share |", "|---|---|"]
    lines += [f"| `{p['op']}` | {p['share_%']}% |" for p in td["profile"]]
    if "stages" in e2e:
        lines += ["", "End-to-end time per stage:", "", "| stage | seconds |", "|---|---|"]
        lines += [f"| {k} | {v:.0f} |" for k, v in e2e["stages"].items()]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
