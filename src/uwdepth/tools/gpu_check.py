"""`make gpu-check`: a few minutes on a CUDA GPU, with the python and torch found there (no .venv, no
network, no DVC), each result printed as it comes and written after each measurement to
reports/bench_gpu.md and reports/bench_gpu.json, under the card's name:

1. the training step with its optimizer, in fp32 and bf16: the default networks at the default size,
   and the paper's (HRNet-18 + DiffNet, full width) at 640x480: frames/s, s/step, peak memory;
2. the loader: 100 steps of train() at the paper configuration from a rendered cache, against the
   bare step (what building and copying batches adds);
3. a kill and a resume: a run stopped after its first checkpoint and resumed, against one that was
   not stopped (on a GPU the weights may differ at the rounding level: docs/gpus.md says why);
4. the device order: a process that claims a GPU through hardware.gpu_locks sees that GPU alone;
5. where DVC is installed, the default pipeline with hardware=gpu at a tenth of its steps.

A measurement that fails is written as its error and the next one runs. Without a GPU it says so in
one line and writes nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from uwdepth.atomic import atomic_write_json, atomic_write_text
from uwdepth.config import AugmentConfig, LossConfig, ModelConfig, SyntheticConfig, load_params
from uwdepth.device import AUTOCAST, has_native_bf16, make_deterministic
from uwdepth.errors import run_cli
from uwdepth.gpus import nvidia_smi
from uwdepth.machine import describe_machine, git_commit
from uwdepth.method.train import RunConfig, train, training_losses
from uwdepth.tools.bench import PAPER_MODEL
from uwdepth.tools.bench.measure import BENCH_LOSS, _synthetic_batch

REPO = Path(__file__).resolve().parents[3]
DEFAULT_SIZE = (64, 96, 8)  # height, width, batch: the default pipeline's step (params.yaml)
PAPER_SIZE = (480, 640, 8)  # the paper's input and Monodepth2's batch
LOADER_STEPS = 100
RESUME_STEPS = 20  # stopped after the checkpoint at half of them
STEP_SHARE = 10  # the pipeline runs a tenth of its steps
SCHEDULE_KEYS = ("train.steps", "train.lr_step", "pretrain.steps", "pretrain.lr_step")
PRECISIONS = ("fp32", "bf16", "fp16")  # bf16 is skipped on a card without it


def gpu_device() -> torch.device:
    """The GPU the check measures (the first visible one)."""
    return torch.device("cuda", 0)


def card_name() -> str:
    """The measured card's name (cuda:0, as CUDA_VISIBLE_DEVICES orders them), with nvidia-smi's
    names of every card on the host where it lists them."""
    names = [line.strip() for line in nvidia_smi("name").splitlines() if line.strip()]
    return torch.cuda.get_device_name(0) + (f" (nvidia-smi: {', '.join(names)})" if names else "")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def step_speed(model: ModelConfig, size: tuple[int, int, int], precision: str, rounds: int,
               device: torch.device) -> dict:
    """One training step with Adam (forward, backward, optimizer; fp16 through a gradient scaler, as
    training runs it) on a random batch [B,3,3,H,W]: median s/step over ``rounds`` after two
    warm-ups, frames/s, peak memory."""
    height, width, batch = size
    if precision == "bf16" and not has_native_bf16(device):
        return {"skipped": "this card has no bf16", "size": f"{width}x{height}, batch {batch}"}
    make_deterministic(device, precision)  # the mode train() runs this precision in
    from uwdepth.models.build import build_networks

    torch.manual_seed(0)
    nets = build_networks(model)
    for net in (nets.depth, nets.pose):
        net.to(device, memory_format=torch.channels_last).train()
    data = {k: v.to(device) for k, v in _synthetic_batch(batch, height, width).items()}
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())
    optimizer = torch.optim.Adam(params, lr=1e-4)
    scaler = torch.amp.GradScaler(device.type, enabled=precision == "fp16")
    torch.cuda.reset_peak_memory_stats(device)
    times = []
    for k in range(rounds + 2):
        start = time.perf_counter()
        loss = training_losses(nets.depth, nets.pose, data, BENCH_LOSS, model, frame_ids=(0, -1, 1),
                               noise_generator=torch.Generator().manual_seed(k), autocast=AUTOCAST[precision])["loss"]
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()
        _sync(device)
        times.append(time.perf_counter() - start)
    seconds = float(np.median(times[2:]))
    return {"size": f"{width}x{height}, batch {batch}", "precision": precision, "seconds_per_step": seconds,
            "frames_per_s": batch / seconds, "peak_memory_mb": torch.cuda.max_memory_allocated(device) / 2**20}


def rendered_cache(folder: Path, height: int, width: int) -> Path:
    """The embedded benchmark, two short scenes, cached at height x width (a few seconds)."""
    from uwdepth.config import HomomorphicConfig
    from uwdepth.data import cache, layout, sources

    raw = folder / "raw"
    raw.mkdir(parents=True)
    sources.build_synthetic(SyntheticConfig(scenes=2, frames=24, width=160, height=120), raw, progress=False)
    _, scenes = layout.load_dataset(raw)
    split = layout.split_scenes(scenes, test_frames=2, val_frames=2, train_only=[])
    cache.build_cache(scenes, split, folder / "cache", width, height, homomorphic=HomomorphicConfig(), progress=False)
    return folder / "cache"


def _run(model: ModelConfig, steps: int, batch: int, device: torch.device, checkpoint_every: int) -> RunConfig:
    """A run as the pipeline makes it on this device (train.precision auto: bf16 where the card has it)."""
    return RunConfig(model=model, loss=LossConfig(alpha=0.1), augment=AugmentConfig(), steps=steps, batch_size=batch,
                     lr_step=steps, checkpoint_every=checkpoint_every, log_every=checkpoint_every,
                     device=device.type, precision="auto", validate=False)


def loader_cost(cache_root: Path, bare_s: float, work: Path, device: torch.device, steps: int | None = None) -> dict:
    """``steps`` of train() at the paper configuration from the cache, against the bare step's
    seconds (:func:`step_speed`): what building, prefetching and copying the batches add."""
    from uwdepth.data.cache import Cache

    steps = steps or LOADER_STEPS
    batch = PAPER_SIZE[2]
    run = _run(PAPER_MODEL, steps, batch, device, checkpoint_every=steps)
    start = time.perf_counter()
    summary = train(run, Cache(cache_root), work / "weights", work / "checkpoint", progress=False)
    seconds = time.perf_counter() - start
    per_step = summary["seconds"] / steps if "seconds" in summary else seconds / steps
    share = max(0.0, 1 - bare_s / per_step) if np.isfinite(bare_s) else None
    return {"steps": steps, "precision": summary["precision"], "wall_s": seconds, "seconds_per_step": per_step,
            "bare_seconds_per_step": bare_s, "loader_share": share}


class _Stop(Exception):
    pass


def resume_check(cache_root: Path, work: Path, device: torch.device, steps: int | None = None) -> dict:
    """The default networks for ``steps`` steps straight, and stopped after the checkpoint at half of
    them and resumed: whether the published weights are the same, and by how much they differ."""
    from uwdepth.data.cache import Cache
    from uwdepth.models import checkpoint as ckpt

    steps = steps or RESUME_STEPS
    cache = Cache(cache_root)
    run = _run(ModelConfig(), steps, DEFAULT_SIZE[2], device, checkpoint_every=steps // 2)
    train(run, cache, work / "straight", work / "ck_straight", progress=False)

    def stop(step, metrics, net):
        if step > steps // 2:
            raise _Stop
    with contextlib.suppress(_Stop):
        train(run, cache, work / "resumed", work / "ck_resumed", log=stop, progress=False)
    summary = train(run, cache, work / "resumed", work / "ck_resumed", progress=False)
    worst = 0.0
    for name in ckpt.WEIGHT_FILES:
        a, b = (torch.load(work / w / name, map_location="cpu", weights_only=True) for w in ("straight", "resumed"))
        worst = max([worst, *(float((a[k].float() - b[k].float()).abs().max()) for k in a
                              if isinstance(a[k], torch.Tensor) and a[k].is_floating_point())])
    return {"steps": steps, "resumed_from": summary["resumed_from"], "identical": worst == 0.0, "max_abs_diff": worst}


PROBE = """
import json, os, sys, torch
from uwdepth.device import claim_compute
compute = claim_compute("cuda", "auto", sys.argv[1])
props = torch.cuda.get_device_properties(0)
print(json.dumps({"claimed": os.environ["CUDA_VISIBLE_DEVICES"], "torch_sees": torch.cuda.device_count(),
                  "uuid": str(getattr(props, "uuid", "")), "precision": compute.precision}))
"""


def device_order(work: Path) -> dict:
    """A process claiming a GPU through a lock folder (hardware.gpu_locks) sees that GPU alone; its
    UUID against nvidia-smi's for the claimed index."""
    # CUDA_VISIBLE_DEVICES kept: the probe claims among the cards this machine gave the check
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO / "src"), os.environ.get("PYTHONPATH")]))}
    result = subprocess.run([sys.executable, "-c", PROBE, str(work / "locks")], env=env, capture_output=True,
                            text=True, timeout=120)
    if result.returncode != 0:
        raise RuntimeError((result.stderr.strip().splitlines() or ["no output"])[-1])
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    smi = dict(line.split(", ") for line in nvidia_smi("index,uuid").splitlines() if ", " in line)
    expected = smi.get(seen["claimed"])
    seen["nvidia_smi_uuid"] = expected
    seen["same_card"] = None if expected is None else expected.removeprefix("GPU-") in seen["uuid"]
    return seen


def tenth_schedule(params_path: Path = REPO / "params.yaml") -> list[str]:
    """`-S key=value` overrides that cut the default schedule (both phases, steps and lr drops) to a tenth."""
    params = load_params(params_path)
    values = {"train.steps": params.train.steps, "train.lr_step": params.train.lr_step,
              "pretrain.steps": params.pretrain.steps, "pretrain.lr_step": params.pretrain.lr_step}
    return [arg for key in SCHEDULE_KEYS for arg in ("-S", f"{key}={max(1, values[key] // STEP_SHARE)}")]


def pipeline_wall_time(repo: Path = REPO) -> dict:
    """The default pipeline with hardware=gpu at a tenth of its steps, in a copy of the working tree:
    wall time and each stage's (`dvc exp run`, which composes hardware=gpu from conf/)."""
    import shutil

    from uwdepth.tools.bench.pipeline import timed_repro

    if shutil.which("dvc") is None:
        return {"skipped": "DVC is not installed here"}
    overrides = ["-S", "hardware=gpu", *tenth_schedule(repo / "params.yaml")]
    def working_tree_only(folder: str, names: list[str]) -> set[str]:  # no environment, no data, no caches
        where = Path(folder).resolve().relative_to(repo.resolve()).as_posix()
        skip = {"__pycache__"} | ({".venv", ".gl", ".whl"} if where == "." else set())
        skip |= {"cache", "tmp"} if where == ".dvc" else set()
        return skip | ({n for n in names if n not in ("README.md", ".gitignore")} if where == "data" else set())

    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(tmp) / "clone"
        shutil.copytree(repo, clone, ignore=working_tree_only, symlinks=True)
        result = timed_repro(clone, command=["dvc", "exp", "run", *overrides])
    return {**result, "overrides": " ".join(overrides[1::2])}


def _figure(result: dict, line: Callable[[dict], str]) -> str:
    return f"failed: {result['error']}" if "error" in result else result.get("skipped") or line(result)


def report_markdown(card: str, results: dict) -> str:
    """reports/bench_gpu.md: every figure measured so far, with the card, commit, date and machine."""
    lines = [f"# GPU check: {card}", "",
             f"Measured by `make gpu-check` on {results['when']} at commit `{results['commit']}`, "
             f"torch {torch.__version__}, CUDA {torch.version.cuda}; host {results['machine'].get('cpu', '?')}.", "",
             "| what | figure |", "|---|---|"]
    for key, what in (("default", "default step"), ("paper", "paper configuration")):
        for precision in PRECISIONS:
            r = results.get(f"{key}_{precision}")
            if r is not None:
                lines.append(f"| {what}, {precision}, with Adam ({r.get('size', '')}) | " + _figure(
                    r, lambda r: f"{r['frames_per_s']:.1f} frames/s, {r['seconds_per_step']:.3f} s/step, "
                                 f"peak {r['peak_memory_mb']:.0f} MB") + " |")
    rows = {"loader": ("train(), paper configuration, {precision}, {steps} steps", lambda r: (
                f"{r['seconds_per_step']:.3f} s/step against {r['bare_seconds_per_step']:.3f} bare: " + (
                    f"{100 * r['loader_share']:.0f} % of the step is the loader" if r["loader_share"] is not None
                    else "the bare step was not measured"))),
            "resume": ("a kill after the checkpoint and a resume, default networks", lambda r: (
                "weights identical" if r["identical"] else f"weights differ by at most {r['max_abs_diff']:.2e}")),
            "device_order": ("a claimed GPU is the one the process sees", lambda r: (
                f"claimed {r['claimed']}, torch sees {r['torch_sees']}, same card as nvidia-smi: {r['same_card']}")),
            "pipeline": ("default pipeline, hardware=gpu, a tenth of its steps", lambda r: (
                f"{r['total_s'] / 60:.1f} min wall"))}
    for key, (what, line) in rows.items():
        if key in results:
            title = what.format(**{"steps": LOADER_STEPS, "precision": "?", **results[key]})
            lines.append(f"| {title} | {_figure(results[key], line)} |")
    stages = results.get("pipeline", {}).get("stages")
    if stages:
        lines += ["", f"Pipeline overrides: `{results['pipeline']['overrides']}`. Stages, seconds:", ""]
        lines += [f"- {stage}: {seconds:.0f}" for stage, seconds in stages.items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uwdepth.tools.gpu_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="reports")
    parser.add_argument("--rounds", type=int, default=20, help="timed steps per measurement")
    args = parser.parse_args(argv)
    os.environ.setdefault("CUDA_DEVICE_ORDER", "PCI_BUS_ID")  # before CUDA starts, as a stage's claim_compute
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    if not torch.cuda.is_available():
        print(f"no GPU: torch {torch.__version__} sees no CUDA device (CUDA build: {torch.version.cuda or 'none'}); "
              "nothing measured, nothing written")
        return 0
    device, card = gpu_device(), card_name()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"gpu-check on {card}, with {sys.executable} (torch {torch.__version__})", flush=True)
    results = {"card": card, "when": datetime.date.today().isoformat(), "commit": git_commit(REPO) or "?",
               "machine": describe_machine()}
    work = Path(tempfile.mkdtemp(prefix="uwdepth-gpu-check-"))
    cache: dict = {}

    def paper_cache() -> Path:
        if "root" not in cache:
            cache["root"] = rendered_cache(work / "data", *PAPER_SIZE[:2])
        return cache["root"]

    def bare_paper_step() -> float:  # the bare step in the precision train() resolves to here
        from uwdepth.device import resolve_precision

        return results.get(f"paper_{resolve_precision('auto', device)}", {}).get("seconds_per_step", float("nan"))

    steps: list[tuple[str, Callable[[], dict]]] = [
        *((f"default_{p}", lambda p=p: step_speed(ModelConfig(), DEFAULT_SIZE, p, args.rounds, device))
          for p in PRECISIONS),
        *((f"paper_{p}", lambda p=p: step_speed(PAPER_MODEL, PAPER_SIZE, p, max(2, args.rounds // 4), device))
          for p in PRECISIONS),
        ("loader", lambda: loader_cost(paper_cache(), bare_paper_step(), work / "loader", device)),
        ("resume", lambda: resume_check(paper_cache(), work / "resume", device)),
        ("device_order", lambda: device_order(work)),
        ("pipeline", pipeline_wall_time),
    ]
    try:
        for name, measure in steps:
            started = time.perf_counter()
            try:
                results[name] = measure()
            except Exception as err:  # noqa: BLE001 - a failed measurement is a result; the next one runs
                results[name] = {"error": f"{type(err).__name__}: {' '.join(str(err).split())[:300]}"}
            torch.cuda.empty_cache()  # each measurement, and the pipeline's processes, start from a free card
            print(f"{name} ({time.perf_counter() - started:.0f} s): {json.dumps(results[name], default=str)}",
                  flush=True)
            atomic_write_json(out / "bench_gpu.json", results)
            atomic_write_text(out / "bench_gpu.md", report_markdown(card, results))
    finally:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    print(f"wrote {out / 'bench_gpu.md'} and {out / 'bench_gpu.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
