"""Stage pretrain: the rows' starts, one per seed in pretrain.seeds (data/models/pretrain/s<seed>).
Monodepth2's recipe in air on the benchmark's twin scenes (the embedded analogue of KITTI weights;
rendered beside FLSea or footage with data.embedded_twin), then, with pretrain.underwater_steps,
underwater on the training frames; or train.init_from's published weights, checked, as every
seed's start. The seeds train side by side."""

import sys
from pathlib import Path

from uwdepth.atomic import to_json
from uwdepth.config import load_params, resolution_scale
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import run_cli
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.method.launch import hand_to_ranks, launched_rank, rank_outputs
from uwdepth.method.runs import plan_stage, remove_watch, train_side_by_side
from uwdepth.method.starts import StartRecipe, copy_start, imagenet_or_refuse, phase_jobs
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import build_networks
from uwdepth.models.checkpoint import start_folder

OUT, LIVE, SUMMARY = Path("data/models/pretrain"), Path("reports/train/pretrain"), Path("reports/train/pretrain.json")
WORK, WATCH = Path("data/checkpoints/pretrain"), Path("reports/live/pretrain")


def main(argv=None):
    params = load_params()
    compute = claim_compute(params.train.device, params.train.precision, params.hardware.gpu_locks)
    if hand_to_ranks(params.hardware, Path(__file__), [], "pretrain", cuda=compute.device.type == "cuda"):
        return
    train = compute.applied_to(params.train)
    cfg, seeds = params.pretrain, params.pretrain.seeds
    cache = Cache("data/cache", verify=launched_rank() == 0)  # one rank hashes the cache, not every one
    loss, augment = params.start_recipe()  # Monodepth2's own, in both phases
    scale = resolution_scale(params.preprocess.reference_width, cache.width)
    recipe = StartRecipe(train, params.model, loss, augment, cfg, scale, cache.root, WORK, WATCH, depth_metrics)
    workers, threads, gpus = plan_stage(len(seeds), train.device, params.hardware)

    def phase(name: str, steps: int, lr_step: int, use_twin: bool, weights: Path, *, curves: Path,
              starts: dict[int, Path | None]) -> dict:
        """One phase for every seed, side by side; its summaries by seed."""
        jobs = phase_jobs(recipe, name=name, steps=steps, lr_step=lr_step, use_twin=use_twin, weights=weights,
                          curves=curves, starts=starts)
        return {f"s{seed}": r for seed, r in zip(seeds, train_side_by_side(jobs, workers, threads, gpus))}

    with rank_outputs() as out:  # every rank trains, rank 0 publishes
        weights, curves = out.dir(OUT), out.dir(LIVE)
        info = {"seeds": seeds, "workers": workers, "threads_per_worker": threads, "compute": compute.describe(),
                "phases": {}}
        starts = dict.fromkeys(seeds)
        if params.train.init_from:
            source = Path(params.train.init_from)
            nets = build_networks(params.model)
            ckpt.load_weights(source, nets.depth, nets.pose)  # refuses a mismatching architecture here
            starts, info["from"] = dict.fromkeys(seeds, source), f"{source} (every seed)"
        elif not cfg.enabled or not cache.has_in_air():
            info["from"] = imagenet_or_refuse(params.model, refuse=cfg.enabled)
        else:
            air = WORK / "air_weights"
            info["phases"]["in_air"] = phase("in_air", cfg.steps, cfg.lr_step, True, air, curves=curves, starts=starts)
            starts = {seed: start_folder(air, seed) for seed in seeds}
            own = cache.manifest["splits"]["train"]["twin"]
            info["from"] = "in-air twin" if own else "the benchmark's in-air twin, rendered beside the data"
        if cfg.enabled and cfg.underwater_steps:
            info["phases"]["underwater"] = phase("underwater", cfg.underwater_steps, cfg.underwater_lr_step, False,
                                                 weights, curves=curves, starts=starts)
            info["from"] += ", then underwater with Monodepth2's recipe"
        else:
            for seed, start in starts.items():
                if start is not None:
                    copy_start(start, start_folder(weights, seed))
        info["weights"] = any(s is not None for s in starts.values()) or bool(cfg.enabled and cfg.underwater_steps)
        # Only what decides the starts goes beside the weights (timings would change the folder's hash).
        (weights / "INFO.json").write_text(to_json({"weights": info["weights"], "from": info["from"], "seeds": seeds}))
        out.write_json(SUMMARY, info)
    if launched_rank() != 0:
        return
    remove_watch(WATCH)
    print(f"pretrain: {len(seeds)} start(s) from {info['from']}")


if __name__ == "__main__":
    sys.exit(run_cli(main))
