"""The benchmark's measurements: training, data, inference and the machine, each side by side in
this one process, alternating, so that machine drift cancels."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from unittest import mock

import numpy as np
import torch

from uwdepth.config import AugmentConfig, CorrConfig, LossConfig, LvwConfig, ModelConfig, SyntheticConfig
from uwdepth.data import augment
from uwdepth.machine import describe_machine
from uwdepth.memory import GLIBC_ENVIRONMENT
from uwdepth.method import train as training
from uwdepth.method.lanes import NetworkLanes, backward_networks, forward_networks, lanes_for
from uwdepth.method.train import Batcher, predict_poses, training_losses
from uwdepth.models import conv
from uwdepth.models.build import Networks, build_networks
from uwdepth.tools.bench.reference import plain_march, reference_losses, straightforward_homomorphic

# The loss every training measurement runs: the full method at the paper's 25x25 LVW window.
BENCH_LOSS = LossConfig(automask=True, lvw=LvwConfig(enabled=True), corr=CorrConfig(enabled=True))


def _synthetic_batch(batch_size, height, width, seed=0):
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(batch_size, 3, 3, height, width, generator=g)
    K = torch.eye(4).repeat(batch_size, 1, 1)
    K[:, 0, 0] = K[:, 1, 1] = 1.2 * width
    K[:, 0, 2], K[:, 1, 2] = width / 2, height / 2
    return {"inputs": frames, "targets": frames, "prior": torch.rand(batch_size, 1, height, width, generator=g),
            "K": K, "inv_K": torch.linalg.inv(K)}


def _alternate_times(fns: dict, rounds: int, warmup: int = 2) -> dict[str, list[float]]:
    """Seconds of every call of each function, calls interleaved round by round."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return times


def _alternate(fns: dict, rounds: int, warmup: int = 2) -> dict[str, float]:
    """Median seconds per call of each function, calls interleaved round by round."""
    return {k: float(np.median(v)) for k, v in _alternate_times(fns, rounds, warmup).items()}


@torch.no_grad()
def _both_losses(nets, batch: dict, model: ModelConfig, frame_ids, noise) -> tuple[float, float]:
    """The project's and the reference's loss of one batch, without gradients."""
    gen = torch.Generator().manual_seed(1)
    ours = float(training_losses(nets.depth, nets.pose, batch, BENCH_LOSS, model, frame_ids=frame_ids,
                                 noise_generator=gen)["loss"])
    return ours, float(reference_losses(nets.depth, nets.pose, batch, BENCH_LOSS, model, frame_ids=frame_ids,
                                        noise=noise))


def _flops(step: Callable) -> int:
    """The floating-point operations of one call of step, as torch's FLOP counter counts them."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step()
    return counter.get_total_flops()


def bench_training(model: ModelConfig, height: int, width: int, batch_size: int, rounds: int,
                   *, probe: str | None = None, device: torch.device | None = None, bf16: bool | None = None) -> dict:
    """The training step's speed against the reference's, on device (default: the pipeline's
    choice) with bf16 autocast or not (default: the pipeline's, on GPU only)."""
    frame_ids = (0, -1, 1)
    from uwdepth.device import select_device

    device = device or select_device("auto")
    bf16 = device.type == "cuda" if bf16 is None else bf16
    torch.manual_seed(0)
    nets, params = _networks_as_trained(model, device)  # on both sides
    batch = {k: v.to(device) for k, v in _synthetic_batch(batch_size, height, width).items()}
    noise = (torch.randn(2, batch_size, 1, height, width, generator=torch.Generator().manual_seed(1)) * 1e-5).to(device)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    def project_step(lanes: NetworkLanes | None = None):
        gen = torch.Generator().manual_seed(1)
        loss = training_losses(nets.depth, nets.pose, batch, BENCH_LOSS, model, frame_ids=frame_ids,
                               noise_generator=gen, autocast=bf16,
                               lanes=lanes)["loss"]
        backward_networks(lanes, loss)
        for p in params:
            p.grad = None
        sync()
        return loss

    def reference_step():
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = reference_losses(nets.depth, nets.pose, batch, BENCH_LOSS, model, frame_ids=frame_ids, noise=noise)
        loss.float().backward()
        for p in params:
            p.grad = None
        sync()
        return loss

    ours, ref = _both_losses(nets, batch, model, frame_ids, noise)
    with lanes_for(device, model) as lanes:  # the networks side by side where training runs them so
        def as_trained():
            return project_step(lanes)

        if probe is not None:  # a child process measuring one side's peak memory
            for _ in range(3):
                (as_trained if probe == "project" else reference_step)()
            return {"peak_rss_mb": peak_rss_mb()}
        seconds = _alternate({"project": as_trained, "reference": reference_step}, rounds)
    # The profiler and the FLOP counter see only the calling thread: both take the step without the
    # lanes, the same ops one after the other.
    profile = _profile(project_step)
    flops = _flops(project_step)
    return {"device": str(device), "bf16_autocast": bf16, "height": height, "width": width, "batch": batch_size,
            "lanes": list(lanes.lane_threads) if lanes is not None else None, "encoder": model.encoder,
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


def paper_probe(height: int, width: int, batch: int, limit_gb: float) -> dict:
    """One child's measurement: two timed steps after one warm-up, under an address-space limit."""
    resource.setrlimit(resource.RLIMIT_AS, (int(limit_gb * 2**30), resource.RLIM_INFINITY))
    model = ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0)
    nets = build_networks(model)
    data = _synthetic_batch(batch, height, width)
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())
    times = []
    for k in range(3):
        start = time.perf_counter()
        loss = training_losses(nets.depth, nets.pose, data, BENCH_LOSS, model, frame_ids=(0, -1, 1),
                               noise_generator=torch.Generator().manual_seed(k))["loss"]
        loss.backward()
        for p in params:
            p.grad = None
        times.append(time.perf_counter() - start)
    step = float(np.median(times[1:]))
    return {"seconds_per_step": step, "frames_per_s": batch / step, "peak_rss_mb": peak_rss_mb(),
            "height": height, "width": width}


def projection(frames_per_s: float, frames: int = FLSEA_TRAIN_FRAMES, epochs: int = PAPER_EPOCHS) -> dict:
    """Hours for the paper's full FLSea training at a measured training speed."""
    return {"frames": frames, "epochs": epochs, "hours": frames * epochs / frames_per_s / 3600}


def peak_rss_mb() -> float:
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


def bench_data(height: int, width: int, batch_size: int, rounds: int) -> dict:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (600, height, width, 3), dtype=np.uint8)
    cutoff = 0.25  # a quarter of the Nyquist frequency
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


def _tree_sha256(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            digest.update(str(path.relative_to(folder)).encode() + path.read_bytes())
    return digest.hexdigest()


def bench_rendering(cfg: SyntheticConfig) -> dict:
    """The embedded benchmark rendered as download_split renders it (scenes in as many processes as
    this process may use, the bracket-then-bisect march) against the first renderer (one process,
    plain_march), and whether every file written is byte for byte the same."""

    from uwdepth.data import sources, synthetic

    workers = len(os.sched_getaffinity(0))
    seconds, digests = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for side in ("plain", "project"):
            raw = Path(tmp) / side
            raw.mkdir()
            start = time.perf_counter()
            if side == "plain":
                with mock.patch.object(synthetic, "march", plain_march):
                    sources.build_synthetic(cfg, raw, progress=False, workers=1)
            else:
                sources.build_synthetic(cfg, raw, progress=False, workers=workers)
            seconds[side] = time.perf_counter() - start
            digests[side] = _tree_sha256(raw)
    return {"scenes": cfg.scenes, "frames": cfg.frames, "size": [cfg.width, cfg.height], "workers": workers,
            "plain_s": seconds["plain"], "project_s": seconds["project"],
            "speedup": seconds["plain"] / seconds["project"], "identical": digests["plain"] == digests["project"]}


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


def machine() -> dict:
    return describe_machine()


STEP_PROBE = Path(__file__).with_name("step_probe.py")


def _probe_step(src: Path, threads: int, steps: int, keep: bool = False, env: dict | None = None) -> dict:
    env = {**os.environ, **(env or {}), "PYTHONPATH": str(src), "OMP_NUM_THREADS": str(threads)}
    result = subprocess.run([sys.executable, str(STEP_PROBE), str(threads), str(steps)] + (["keep"] if keep else []),
                            env=env, capture_output=True, text=True, timeout=1800)
    if result.returncode != 0:
        raise RuntimeError(f"step probe on {src} failed: {result.stderr.strip().splitlines()[-1:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def bench_allocator(threads: tuple[int, ...] = (1, 2), rounds: int = 3, steps: int = 10) -> dict:
    """The default step in fresh processes with and without keeping freed memory in the process
    (``uwdepth.memory``, which training's loop applies), alternating. Returns per thread count the
    median seconds per step of each side and the speedup."""
    here = Path(__file__).resolve().parents[3]
    out = {}
    for n in threads:
        seen = {"keep": [], "default": []}
        for _ in range(rounds):
            for side in seen:
                seen[side].append(_probe_step(here, n, steps, keep=side == "keep")["seconds_per_step"])
        keep, default = float(np.median(seen["keep"])), float(np.median(seen["default"]))
        out[f"threads{n}"] = {"keep_s": keep, "default_s": default, "speedup": default / keep}
    return out


def bench_against_commit(ref: str, threads: tuple[int, ...] = (1, 2), rounds: int = 5, steps: int = 10) -> dict:
    """The default training step of this checkout against the commit ``ref`` (its src/ taken with
    git archive), each in fresh child processes, alternating round by round so drift cancels.
    Returns per thread count the median seconds per step of each side, the speedup and both losses."""
    import tarfile
    import tempfile

    here = Path(__file__).resolve().parents[3]  # this checkout's src/
    commit = subprocess.run(["git", "rev-parse", "--short", ref], cwd=here, capture_output=True, text=True,
                            check=True).stdout.strip()
    out = {"commit": commit}
    with tempfile.TemporaryDirectory() as tmp:
        archive = Path(tmp) / "src.tar"
        subprocess.run(["git", "archive", "-o", str(archive), commit, "src"], cwd=here.parent, check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(tmp, filter="data")
        # each as its training runs (now keeps freed memory), and the earlier code given the same setting
        sides = {"before": (Path(tmp) / "src", {}), "now": (here, {}),
                 "before_allocator": (Path(tmp) / "src", GLIBC_ENVIRONMENT)}
        for n in threads:
            seen = {side: [] for side in sides}
            losses, layouts = {}, {}
            for _ in range(rounds):
                for side, (src, env) in sides.items():
                    probe = _probe_step(src, n, steps, keep=side == "now", env=env)
                    seen[side].append(probe["seconds_per_step"])
                    losses[side], layouts[side] = probe["loss"], probe["channels_last"]
            before, now = float(np.median(seen["before"])), float(np.median(seen["now"]))
            same = float(np.median(seen["before_allocator"]))
            out[f"threads{n}"] = {"before_s": before, "now_s": now, "speedup": before / now,
                                  "before_frames_per_s": 8 / before, "now_frames_per_s": 8 / now,
                                  "before_allocator_s": same, "speedup_same_allocator": same / now,
                                  "loss_before": losses["before"], "loss_now": losses["now"],
                                  "channels_last_before": layouts["before"], "channels_last_now": layouts["now"]}
    return out


def _pose_per_source(pose_net, inputs: torch.Tensor, frame_ids) -> list[torch.Tensor]:
    """Without the lever "both pairs in one pose-net call": one call per source, as Monodepth2
    does and as training did before (the same computation up to rounding)."""
    from uwdepth.method.geometry import pose_from_parameters

    target = inputs[:, 0]
    poses = []
    for j, fid in enumerate(frame_ids[1:], start=1):
        axis, trans = pose_net(torch.cat([inputs[:, j], target], 1) if fid < 0 else torch.cat([target, inputs[:, j]], 1))
        poses.append(pose_from_parameters(axis.float(), trans.float(), invert=fid < 0))
    return poses


def _photometric_by_autograd(x: torch.Tensor, y: torch.Tensor, alpha: float) -> torch.Tensor:
    """ssim._PhotometricError's forward as plain ops, for autograd to derive the backward
    (the lever "photometric_by_hand" off). x: [N,B,C,H,W]; y: [B,C,H,W]. Returns [N,B,1,H,W]."""
    from uwdepth.method.ssim import ssim_loss

    return alpha * (x - y).abs().mean(2, keepdim=True) + (1 - alpha) * ssim_loss(x, y).mean(2, keepdim=True)


def _with_autograd_photometric(step):
    """The step with the photometric error's hand-written backward off: the same forward
    arithmetic, recorded by autograd."""
    from uwdepth.method import ssim

    def run():
        with mock.patch.object(ssim._PhotometricError, "apply", _photometric_by_autograd):
            return step()
    return run


def _weight_grads_by_matmul(enabled: bool):
    """Leave models.conv's matrix-product weight gradients as they are, or turn them off."""
    if enabled:
        return contextlib.nullcontext()
    return mock.patch.multiple(conv, MATMUL_RATIO_CHANNELS_LAST=float("inf"), MATMUL_RATIO_CONTIGUOUS=float("inf"))


# Levers measured on top of another lever rather than on the bare step: the matrix-product weight
# gradients pay on channels_last tensors only, which training always uses.
LEVER_AGAINST = {"matmul_weight_grads": "channels_last"}


def bench_levers(height: int, width: int, batch_size: int, rounds: int, compile_loss: bool = True) -> dict:
    """Each lever of the default step (resnet18 x0.25, the full method's loss) against the step as
    training runs it without any of them (NCHW, one pose-net call per source, the eager loss, autograd's
    photometric backward, oneDNN's weight gradients; LEVER_AGAINST names the exceptions), all alternating in this process. Returns seconds per step and speedup per lever."""
    import copy

    from uwdepth.method.losses import self_supervised_loss

    model, frame_ids = ModelConfig(), (0, -1, 1)
    loss = LossConfig(automask=True, lvw=LvwConfig(enabled=True, kernel=3), corr=CorrConfig(enabled=True))
    torch.manual_seed(0)
    nets = build_networks(model)
    batch = _synthetic_batch(batch_size, height, width)
    channels_last = copy.deepcopy(nets)
    channels_last.depth.to(memory_format=torch.channels_last)
    channels_last.pose.to(memory_format=torch.channels_last)
    compiled = torch.compile(self_supervised_loss, dynamic=False) if compile_loss else None

    def step(networks=nets, *, autocast=False, loss_fn=self_supervised_loss, poses=_pose_per_source,
             photometric_by_hand=False, lanes=None, matmul_weight_grads=False):
        def run():
            params = list(networks.depth.parameters()) + list(networks.pose.parameters())
            with mock.patch.object(training, "predict_poses", poses), _weight_grads_by_matmul(matmul_weight_grads):
                out = training_losses(networks.depth, networks.pose, batch, loss, model, frame_ids=frame_ids,
                                      noise_generator=torch.Generator().manual_seed(1), autocast=autocast,
                                      loss_fn=loss_fn, lanes=lanes)
                backward_networks(lanes, out["loss"].float())
            for p in params:
                p.grad = None
            return float(out["loss"].detach())
        return run if photometric_by_hand else _with_autograd_photometric(run)

    with lanes_for(torch.device("cpu"), model) as lanes:
        fns = {"step": step(), "channels_last": step(channels_last), "bf16_autocast": step(autocast=True),
               "pose_one_call": step(poses=training.predict_poses), "photometric_by_hand": step(photometric_by_hand=True),
               "matmul_weight_grads": step(channels_last, matmul_weight_grads=True)}
        if lanes is not None:
            fns["lanes"] = step(lanes=lanes)
        compile_s = None
        if compiled is not None:
            fns["compiled_loss"] = step(loss_fn=compiled)
            start = time.perf_counter()
            fns["compiled_loss"]()
            compile_s = time.perf_counter() - start
        losses = {k: fn() for k, fn in fns.items()}
        seconds = _alternate(fns, rounds)
    out = {}
    for name, s in seconds.items():
        against = LEVER_AGAINST.get(name, "step")
        out[name] = {"seconds": s, "against": against, "against_seconds": seconds[against],
                     "speedup": seconds[against] / s, "loss_diff": abs(losses[name] - losses[against])}
    out["compile_first_call_s"] = compile_s
    out["inductor_cache"] = "TORCHINDUCTOR_CACHE_DIR" if "TORCHINDUCTOR_CACHE_DIR" in os.environ else "inductor's default"
    return out


def bench_processes(steps: int = 6) -> dict:
    """Three seeds side by side, the way a train stage runs them on CPU: three processes of one
    thread each against one process of every core, run three times. Returns frames/s of each plan."""
    here = Path(__file__).resolve().parents[3]
    cores = len(os.sched_getaffinity(0))
    env = {**os.environ, "PYTHONPATH": str(here), "OMP_NUM_THREADS": "1"}
    start = time.perf_counter()
    children = [subprocess.Popen([sys.executable, str(STEP_PROBE), "1", str(steps), "keep"], env=env,
                                 stdout=subprocess.PIPE, text=True) for _ in range(3)]
    per_step = [json.loads(c.communicate(timeout=1800)[0].strip().splitlines()[-1])["seconds_per_step"] for c in children]
    side_by_side = 3 * 8 / float(np.median(per_step))
    one = _probe_step(here, cores, steps, keep=True)["seconds_per_step"]
    return {"three_processes_1_thread_frames_per_s": side_by_side, f"one_process_{cores}_threads_frames_per_s": 8 / one,
            "wall_s": time.perf_counter() - start, "cores": cores}


def _networks_as_trained(model: ModelConfig, device: torch.device | None = None) -> tuple[Networks, list]:
    """Fresh networks in channels_last, as training runs them (on device, if given), and their parameters."""
    nets = build_networks(model)
    for net in (nets.depth, nets.pose):
        net.to(device, memory_format=torch.channels_last)
    return nets, list(nets.depth.parameters()) + list(nets.pose.parameters())


def _uwdepth_sides(nets: Networks, params: list, batch: dict, loss: LossConfig, model: ModelConfig,
                   *, lanes: NetworkLanes | None) -> dict:
    """uwdepth's step as training runs it ("uwdepth"), the same step with one lever off at a time, and
    the networks alone (the floor of any loss): name -> a call that takes one step and returns its loss."""
    def ours(lanes: NetworkLanes | None = lanes) -> float:
        out = training_losses(nets.depth, nets.pose, batch, loss, model, frame_ids=(0, -1, 1),
                              noise_generator=torch.Generator().manual_seed(1), lanes=lanes)
        backward_networks(lanes, out["loss"])
        for p in params:
            p.grad = None
        return float(out["loss"].detach())

    def ours_onednn_weight_grads() -> float:
        """The lever off: every weight gradient from oneDNN, small maps included."""
        with _weight_grads_by_matmul(False):
            return ours()

    def ours_pose_per_source() -> float:
        """The lever off: one pose-net call per source."""
        with mock.patch.object(training, "predict_poses", _pose_per_source):
            return ours()

    def networks_alone() -> float:
        """Both networks' forward and backward (as ours runs them), a trivial loss."""
        outputs, poses = forward_networks(lanes, lambda: nets.depth(batch["inputs"][:, 0]),
                                          lambda: predict_poses(nets.pose, batch["inputs"], (0, -1, 1)))
        total = sum(v.mean() for v in outputs.values()) + sum(T.mean() for T in poses)
        backward_networks(lanes, total)
        for p in params:
            p.grad = None
        return float(total.detach())

    sides = {"uwdepth": ours, "onednn_weight_grads": ours_onednn_weight_grads, "pose_per_source": ours_pose_per_source,
             "autograd_photometric": _with_autograd_photometric(ours), "networks": networks_alone}
    if lanes is not None:  # the lever off: both networks on every thread, one after the other
        sides["one_after_another"] = partial(ours, None)
    return sides


def bench_monodepth2(height: int, width: int, batch_size: int, rounds: int) -> dict:
    """uwdepth's step against the original Monodepth2 ``Trainer.process_batch`` plus backward, at
    full width (ResNet-18 depth and separate pose networks), Monodepth2's loss, fp32, alternating."""
    from uwdepth.tools.bench.monodepth2 import monodepth2_imports, monodepth2_step

    batch = _synthetic_batch(batch_size, height, width)
    model = ModelConfig(width=1.0, pose_width=1.0)
    loss = LossConfig(alpha=0.15, smoothness=1e-3, automask=True)  # Monodepth2's: 0.85 SSIM + 0.15 L1, automasking
    try:
        with monodepth2_imports() as trainer, lanes_for(torch.device("cpu"), model) as lanes:  # ours as training runs it
            original = monodepth2_step(trainer, batch["inputs"], batch["K"])
            nets, params = _networks_as_trained(model)
            sides = {"monodepth2": original, **_uwdepth_sides(nets, params, batch, loss, model, lanes=lanes)}
            times = _alternate_times(sides, rounds)
            seconds = {k: float(np.median(v)) for k, v in times.items()}
    except ImportError as err:
        return {"note": f"the monodepth2 package is not installed ({err})"}
    return {"height": height, "width": width, "batch": batch_size,
            "monodepth2_frames_per_s": batch_size / seconds["monodepth2"],
            "uwdepth_frames_per_s": batch_size / seconds["uwdepth"], "speedup": seconds["monodepth2"] / seconds["uwdepth"],
            "round_speedups": [a / b for a, b in zip(times["monodepth2"], times["uwdepth"])],
            "onednn_weight_grads_s": seconds["onednn_weight_grads"], "pose_per_source_s": seconds["pose_per_source"],
            "autograd_photometric_s": seconds["autograd_photometric"],
            "networks_s": seconds["networks"], "one_after_another_s": seconds.get("one_after_another"),
            "lanes": list(lanes.lane_threads) if lanes is not None else None}
