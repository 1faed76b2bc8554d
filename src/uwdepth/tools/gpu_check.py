"""`make gpu-check`: a few minutes on a CUDA GPU, measured in one process, written to
reports/bench_gpu.md under the card's name (nvidia-smi's):

- the default training step's frames/s, in fp32 and in bf16 autocast (the pipeline's choice on GPU);
- the paper configuration (HRNet-18 + DiffNet, full width) at its 640x480 input: s/step, peak memory;
- the whole default pipeline with hardware=gpu at a tenth of its steps, in a fresh clone: wall time.

Without a GPU it says so in one line and writes nothing. The step timings reuse the CPU benchmark's
pieces (uwdepth.tools.bench).
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from uwdepth.atomic import atomic_write_text
from uwdepth.config import ModelConfig, load_params
from uwdepth.errors import run_cli
from uwdepth.gpus import nvidia_smi
from uwdepth.machine import git_commit
from uwdepth.method.train import training_losses
from uwdepth.tools.bench import PAPER_MODEL
from uwdepth.tools.bench.measure import BENCH_LOSS, _synthetic_batch, bench_training, machine
from uwdepth.tools.bench.pipeline import timed_repro

REPO = Path(__file__).resolve().parents[3]
DEFAULT_SIZE = (64, 96, 8)  # height, width, batch: the default pipeline's step (params.yaml)
PAPER_SIZE = (480, 640, 8)  # the paper's input and Monodepth2's batch
STEP_SHARE = 10  # the pipeline runs a tenth of its steps
SCHEDULE_KEYS = ("train.steps", "train.lr_step", "pretrain.steps", "pretrain.lr_step")


def gpu_device() -> torch.device:
    """The GPU the check measures (the first visible one)."""
    return torch.device("cuda", 0)


def card_name() -> str:
    """The measured card's name (cuda:0, as CUDA_VISIBLE_DEVICES orders them), with nvidia-smi's
    names of every card on the host where it lists them."""
    names = [line.strip() for line in nvidia_smi("name").splitlines() if line.strip()]
    return torch.cuda.get_device_name(0) + (f" (nvidia-smi: {', '.join(names)})" if names else "")


def default_step(device: torch.device, rounds: int, size: tuple[int, int, int]) -> dict:
    """The default step's frames/s in fp32 and in bf16 autocast (CPU benchmark's bench_training)."""
    height, width, batch = size
    return {name: bench_training(ModelConfig(), height, width, batch, rounds, device=device, bf16=bf16)
            ["project_frames_per_s"] for name, bf16 in (("fp32", False), ("bf16", True))}


def paper_step(device: torch.device, rounds: int, size: tuple[int, int, int]) -> dict:
    """The paper configuration's step at its input in bf16 autocast: median s/step over `rounds` after
    one warm-up, and the peak GPU memory the step allocated."""
    height, width, batch = size
    from uwdepth.models.build import build_networks

    torch.manual_seed(0)
    nets = build_networks(PAPER_MODEL)
    for net in (nets.depth, nets.pose):
        net.to(device, memory_format=torch.channels_last).train()
    data = {k: v.to(device) for k, v in _synthetic_batch(batch, height, width).items()}
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())
    torch.cuda.reset_peak_memory_stats(device)
    times = []
    for k in range(rounds + 1):
        start = time.perf_counter()
        loss = training_losses(nets.depth, nets.pose, data, BENCH_LOSS, PAPER_MODEL, (0, -1, 1),
                               torch.Generator().manual_seed(k), autocast=True)["loss"]
        loss.backward()
        for p in params:
            p.grad = None
        torch.cuda.synchronize(device)
        times.append(time.perf_counter() - start)
    return {"height": height, "width": width, "batch": batch, "seconds_per_step": float(np.median(times[1:])),
            "peak_memory_mb": torch.cuda.max_memory_allocated(device) / 2**20}


def tenth_schedule(params_path: Path = REPO / "params.yaml") -> list[str]:
    """`-S key=value` overrides that cut the default schedule (both phases, steps and lr drops) to a tenth."""
    params = load_params(params_path)
    values = {"train.steps": params.train.steps, "train.lr_step": params.train.lr_step,
              "pretrain.steps": params.pretrain.steps, "pretrain.lr_step": params.pretrain.lr_step}
    return [arg for key in SCHEDULE_KEYS for arg in ("-S", f"{key}={max(1, values[key] // STEP_SHARE)}")]


def pipeline_wall_time(repo: Path = REPO) -> dict:
    """The default pipeline with hardware=gpu at a tenth of its steps, in a fresh clone of repo: wall
    time and each stage's (`dvc exp run`, which composes hardware=gpu from conf/)."""
    overrides = ["-S", "hardware=gpu", *tenth_schedule(repo / "params.yaml")]
    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
        result = timed_repro(clone, command=["dvc", "exp", "run", *overrides])
    return {**result, "overrides": " ".join(overrides[1::2])}


def report_markdown(card: str, results: dict) -> str:
    """reports/bench_gpu.md: every figure with the card, commit, date and machine it was measured on."""
    step, paper, pipe = results["default_step"], results["paper_step"], results["pipeline"]
    lines = [f"# GPU check: {card}", "",
             f"Measured by `make gpu-check` on {results['when']} at commit `{results['commit']}`, "
             f"torch {torch.__version__}, CUDA {torch.version.cuda}; host {results['machine'].get('cpu', '?')}.", "",
             "| what | figure |", "|---|---|",
             f"| default step, fp32 ({step['size']}) | {step['fp32']:.1f} frames/s |",
             f"| default step, bf16 autocast ({step['size']}) | {step['bf16']:.1f} frames/s |",
             f"| paper configuration at {paper['width']}x{paper['height']}, batch {paper['batch']}, bf16 | "
             f"{paper['seconds_per_step']:.3f} s/step, peak {paper['peak_memory_mb']:.0f} MB |",
             f"| default pipeline, hardware=gpu, a tenth of its steps | {pipe['total_s'] / 60:.1f} min wall |", "",
             f"Pipeline overrides: `{pipe['overrides']}`. Stages, seconds:", ""]
    lines += [f"- {stage}: {seconds:.0f}" for stage, seconds in pipe["stages"].items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uwdepth.tools.gpu_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="reports")
    parser.add_argument("--rounds", type=int, default=20, help="timed steps per measurement")
    args = parser.parse_args(argv)
    if not torch.cuda.is_available():
        print(f"no GPU: torch {torch.__version__} sees no CUDA device (CUDA build: {torch.version.cuda or 'none'}); "
              "nothing measured, nothing written")
        return 0
    device, card = gpu_device(), card_name()
    print(f"gpu-check on {card}", flush=True)
    results = {"card": card, "when": datetime.date.today().isoformat(), "commit": git_commit(REPO) or "?",
               "machine": machine(),
               "default_step": {**default_step(device, args.rounds, DEFAULT_SIZE),
                                "size": f"{DEFAULT_SIZE[1]}x{DEFAULT_SIZE[0]}, batch {DEFAULT_SIZE[2]}"},
               "paper_step": paper_step(device, max(2, args.rounds // 4), PAPER_SIZE)}
    torch.cuda.empty_cache()  # the pipeline's own processes get the memory the steps above cached
    results["pipeline"] = pipeline_wall_time()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "bench_gpu.md", report_markdown(card, results))
    print(f"wrote {out / 'bench_gpu.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
