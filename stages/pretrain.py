"""Stage pretrain: the rows' starts, one per seed in pretrain.seeds (data/models/pretrain/s<seed>).
Monodepth2's recipe in air on the benchmark's twin scenes (the embedded analogue of KITTI weights;
rendered beside FLSea or footage with data.embedded_twin), then, with pretrain.underwater_steps,
underwater on the training frames; or train.init_from's published weights, checked, as every
seed's start. The seeds train side by side."""

import dataclasses
import shutil
import sys
from pathlib import Path

from uwdepth.atomic import to_json
from uwdepth.config import LossConfig, load_params, resolution_scale, start_augment
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import ConfigError, run_cli
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.method.launch import hand_to_ranks, launched_rank, rank_outputs
from uwdepth.method.runs import plan_stage, remove_watch, train_side_by_side
from uwdepth.method.train import RunConfig
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import build_networks
from uwdepth.models.checkpoint import start_folder

OUT, LIVE, SUMMARY = Path("data/models/pretrain"), Path("reports/train/pretrain"), Path("reports/train/pretrain.json")
WORK, WATCH = Path("data/checkpoints/pretrain"), Path("reports/live/pretrain")


DIFFNET_WEIGHTS = "https://github.com/brandleyzhou/DIFFNet#trained-weights-on-kitti"


def imagenet_or_refuse(model, refuse: bool) -> str:
    """Where the runs start without an in-air phase: ImageNet encoders, random weights when pretrain
    is off (on purpose), or, with pretrain on and no twin to train on, nothing: that stops the
    pipeline with one line naming what to download."""
    if model.pretrained or model.pose_pretrained:
        return f"ImageNet encoders ({model.pretrained or 'random depth encoder'}), loaded by each run"
    if not refuse:
        return "random initialisation"
    wanted = (f"DiffNet's diffnet_640x192 folder ({DIFFNET_WEIGHTS})" if model.encoder == "hrnet18"
              else "Monodepth2's mono_640x192 folder (https://github.com/nianticlabs/monodepth2)")
    raise ConfigError(f"params.yaml: this data has no in-air twin to pretrain on and nothing to start from: set "
                      f"train.init_from to {wanted}, or model.pretrained to an ImageNet file, or "
                      "data.embedded_twin: true to pretrain on the benchmark's; pretrain.enabled: false trains "
                      "from random weights")


def main(argv=None):
    params = load_params()
    compute = claim_compute(params.train.device, params.train.precision, params.hardware.gpu_locks)
    if hand_to_ranks(params.hardware, Path(__file__), [], "pretrain", cuda=compute.device.type == "cuda"):
        return
    train = compute.applied_to(params.train)
    cfg = params.pretrain
    cache = Cache("data/cache", verify=launched_rank() == 0)  # one rank hashes the cache, not every one
    # Monodepth2's own recipe in both phases: alpha 0.15, no underwater additions (their settings at
    # defaults, so that changing them does not invalidate the starts).
    loss = LossConfig(alpha=0.15, smoothness=params.pretrain.smoothness, automask=params.loss.automask)
    augment = start_augment(params.augment)
    scale = resolution_scale(params.preprocess.reference_width, cache.width)

    seeds = cfg.seeds
    workers, threads, gpus = plan_stage(len(seeds), train.device, params.hardware)

    def phase(name: str, steps: int, lr_step: int, use_twin: bool, weights: Path, curves: Path,
              starts: dict[int, Path | None]) -> dict:
        """One phase for every seed, side by side; its summaries by seed."""
        jobs = []
        for k, seed in enumerate(seeds):
            run = RunConfig.from_config(train, params.model, loss, augment, seed, steps=steps,
                                        use_twin=use_twin, scale=scale, lr_step=lr_step)
            # the start is where its recipe ends, not a row's choice, and checkpoints on its own interval
            run = dataclasses.replace(run, keep="last", checkpoint_every=cfg.checkpoint_every,
                                      frame_ids=tuple(cfg.frame_ids if use_twin else train.frame_ids))
            work = WORK / f"s{seed}" / name
            jobs.append((run, cache.root, start_folder(weights, seed), work, start_folder(curves, seed) / name,
                         starts[seed], k == 0, start_folder(WATCH, seed) / name, depth_metrics))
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
            info["phases"]["in_air"] = phase("in_air", cfg.steps, cfg.lr_step, True, air, curves, starts)
            own = cache.manifest["splits"]["train"]["twin"]
            starts = {seed: start_folder(air, seed) for seed in seeds}
            info["from"] = "in-air twin" if own else "the benchmark's in-air twin, rendered beside the data"
        if cfg.enabled and cfg.underwater_steps:
            info["phases"]["underwater"] = phase("underwater", cfg.underwater_steps, cfg.underwater_lr_step, False,
                                                 weights, curves, starts)
            info["from"] += ", then underwater with Monodepth2's recipe"
        else:
            for seed, start in starts.items():
                if start is None:
                    continue
                start_folder(weights, seed).mkdir()
                for name in [*ckpt.WEIGHT_FILES, ckpt.MODEL_INFO]:
                    if (start / name).exists():
                        shutil.copy2(start / name, start_folder(weights, seed) / name)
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
