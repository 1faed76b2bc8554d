"""`make bench`: training, data and inference speed of the project's code, side by side.

Each comparison runs both sides in this one process, alternating, so machine drift cancels; the
figures land in reports/bench.json and reports/bench.md. The package's modules hold one job each:
``reference`` (the plain implementations timed against), ``measure`` (the measurements),
``pipeline`` (DVC and end-to-end timings) and ``markdown`` (the report).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import torch

from uwdepth.config import ModelConfig, SyntheticConfig
from uwdepth.memory import keep_freed_memory
from uwdepth.tools.bench import measure
from uwdepth.tools.bench.markdown import bench_markdown
from uwdepth.tools.bench.pipeline import bench_dvc, bench_end_to_end

PAPER_MODEL = ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0)
BEFORE_SPEEDUP = "befb018"  # main before the depthwise box filters and the single photometric call


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m uwdepth.tools.bench", description=__doc__.split("\n\n")[0])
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
    parser.add_argument("--against", default=BEFORE_SPEEDUP,
                        help="the commit whose training step today's is timed against (default: %(default)s, "
                             "main before the faster loss path)")
    return parser


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.out)
    if args.paper_probe:  # a child process of measure.paper_size_step
        h, w, b, limit = args.paper_probe
        print(json.dumps(measure.paper_probe(int(h), int(w), int(b), float(limit))))
        return 0
    if args.rss_probe:  # a child process of measure.peak_rss_per_side
        keep_freed_memory()  # as training allocates
        h, w, b = args.probe_size
        model = PAPER_MODEL if args.probe_config == "paper" else ModelConfig()
        print(json.dumps(measure.bench_training(model, h, w, b, 1, probe=args.rss_probe)))
        return 0
    if args.end_to_end:
        result = bench_end_to_end(Path.cwd(), out, in_place=args.in_place)
        print(f"end to end: {result['total_s'] / 60:.1f} min")
        return 0
    previous = json.loads((out / "bench.json").read_text()) if (out / "bench.json").exists() else {}
    results = measure_all(args.tiny, args.paper_size, previous, args.against)
    e2e = out / "bench_e2e.json"
    results["end_to_end"] = json.loads(e2e.read_text()) if e2e.exists() else {"note": "not measured"}
    results["peak_rss_mb"] = measure.peak_rss_mb()
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(results, indent=2))
    (out / "bench.md").write_text(bench_markdown(results))
    print((out / "bench.md").read_text())
    return 0


def measure_all(tiny: bool, paper_size: bool, previous: dict, against: str = BEFORE_SPEEDUP) -> dict:
    """Every measurement but the end-to-end run; tiny: seconds-long sizes that only check it works.
    previous: the last bench.json, whose slow 640x480 figure stays until re-measured; against: the
    commit whose default step today's is timed against (skipped in tiny runs and outside a git checkout)."""
    rounds = 2 if tiny else 8
    keeps = keep_freed_memory()  # every side measured in this process allocates as training does
    size, counted_size = ((32, 64), (32, 64)) if tiny else ((64, 96), (96, 128))
    paper_batch = 2 if tiny else 8
    results = {"machine": {**measure.machine(), "keeps_freed_memory": keeps},
               "matmul_gflop_s": measure.matmul_gflops(256 if tiny else 1024, 0.2 if tiny else 1.5)}
    results["train_default"] = measure.bench_training(ModelConfig(), *size, 8, rounds)
    results["train_paper"] = measure.bench_training(PAPER_MODEL, *counted_size, paper_batch, max(2, rounds // 4))
    results["train_default"]["peak_rss_mb"] = measure.peak_rss_per_side("default", *size, 8)
    results["levers"] = measure.bench_levers(*size, 8, rounds, compile_loss=not tiny)
    # Monodepth2's decoder needs at least 64x96 (its deepest features are reflection-padded), tiny or not.
    results["monodepth2"] = measure.bench_monodepth2(64, 96, 8, rounds)
    if not tiny:
        try:
            results["against_commit"] = measure.bench_against_commit(against)
        except (OSError, RuntimeError, subprocess.CalledProcessError) as err:
            results["against_commit"] = {"note": f"not measured: {err}"}
        results["processes"] = measure.bench_processes()
        results["allocator"] = measure.bench_allocator()
    results["train_paper"]["peak_rss_mb"] = measure.peak_rss_per_side("paper", *counted_size, paper_batch)
    results["data"] = measure.bench_data(*size, 8, rounds)
    results["rendering"] = measure.bench_rendering(
        SyntheticConfig(scenes=2, frames=3, width=64, height=40) if tiny else SyntheticConfig())
    results["data"]["loader_vs_training"] = (results["data"]["loader_frames_per_s"]
                                             / results["train_default"]["project_frames_per_s"])
    with tempfile.TemporaryDirectory() as tmp:
        results["inference"] = measure.bench_inference(ModelConfig(), *size, rounds, Path(tmp))
    results["dvc"] = bench_dvc(Path.cwd()) if not tiny else {"note": "skipped in --tiny"}
    if paper_size:
        results["paper_640x480"] = measure.paper_size_step(*((64, 96) if tiny else (480, 640)))
    elif "paper_640x480" in previous:
        results["paper_640x480"] = previous["paper_640x480"]
    if not torch.cuda.is_available():
        results["gpu"] = {"note": "no GPU on this machine; on one, the same command reports frames/s with bf16 autocast"}
    return results
