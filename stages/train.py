"""Stage train@<ablation>: self-supervised training of one row of the paper's Table I, once per seed;
seed s starts from the pretrain stage's start s."""

import argparse
import sys
from pathlib import Path

from uwdepth.config import load_params, resolution_scale, stage_row
from uwdepth.data.augment import cutoff_span
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import run_cli
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.method.launch import hand_to_ranks, launched_rank
from uwdepth.method.runs import describe_start, plan_stage, pretrained_init, train_ablation
from uwdepth.method.train import RunConfig


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ablation", help="the row to train (default: the one in DVC_STAGE, train@<row>)")
    args = parser.parse_args(argv)
    params = load_params()
    name = stage_row(args.ablation, "train")
    loss, augment = params.ablation(name)
    compute = claim_compute(params.train.device, params.train.precision, params.hardware.gpu_locks)
    if hand_to_ranks(params.hardware, Path(__file__), ["--ablation", name], f"train@{name}",
                     cuda=compute.device.type == "cuda"):
        return
    train = compute.applied_to(params.train)
    cache = Cache("data/cache", verify=launched_rank() == 0)  # one rank hashes the cache, not every one
    workers, threads, gpus = plan_stage(len(train.seeds), train.device, params.hardware, train.workers, train.threads)
    scale = resolution_scale(params.preprocess.reference_width, cache.width)
    runs = [RunConfig.from_config(train, params.model, loss, augment, seed, scale=scale) for seed in train.seeds]
    hom = augment.homomorphic
    effective = {"width": cache.width, "reference_width": params.preprocess.reference_width,
                 "cutoff_range_nyquist": cutoff_span(hom.variant, tuple(hom.cutoff_range)),
                 "lvw_kernel": runs[0].loss.lvw.kernel}
    start = Path("data/models/pretrain")
    seeds = params.train.seeds
    summary = train_ablation(name, runs, cache, Path("data/models") / name, Path("data/checkpoints") / name,
                             live_dir=Path("reports/train") / name, summary_path=Path("reports/train") / f"{name}.json",
                             starts={seed: pretrained_init(start, seed) for seed in seeds},
                             extra={"start": {f"s{seed}": describe_start(start, seed) for seed in seeds},
                                    "effective": effective, "compute": compute.describe()},
                             workers=workers, threads=threads, watch_dir=Path("reports/live") / name,
                             val_metrics=depth_metrics, gpus=gpus)
    if launched_rank() != 0:
        return
    fps = [r["frames_per_s"] for r in summary["runs"].values()]
    print(f"train@{name}: {len(runs)} run(s), {fps} frames/s; LVW window {effective['lvw_kernel']}, "
          f"cutoffs {effective['cutoff_range_nyquist']} of Nyquist at {cache.width} px wide")


if __name__ == "__main__":
    sys.exit(run_cli(main))
