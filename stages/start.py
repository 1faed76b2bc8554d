"""The fixed start (`make start`, outside `dvc repro`): one set of weights every row and seed
fine-tunes from, as the paper fine-tunes every row from DiffNet's published KITTI weights.
Monodepth2's recipe in air on the benchmark's twin scenes (the pretrain stage's in-air phase:
pretrain.steps, pretrain.lr_step, pretrain.frame_ids) at one seed, named in docs/preregistration.md.
Writes --out (default starts/inair) with the weights and provenance.json: commit, seed, data
hashes, recipe, sha256 of each weight file, zero-shot val AbsRel. The folder is committed, so a
fresh clone's `make repro` reads it through train.init_from and never retrains it."""

import argparse
import dataclasses
import json
import shutil
import sys
from pathlib import Path

from uwdepth.atomic import stage_outputs, to_json
from uwdepth.checksum import sha256_of
from uwdepth.config import load_params, resolution_scale
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import ConfigError, run_cli
from uwdepth.evaluation.learning_curve import read_val_curves
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.machine import describe_machine, git_commit, recorded_hash
from uwdepth.method.runs import plan_stage, train_ablation
from uwdepth.method.train import RunConfig
from uwdepth.models import checkpoint as ckpt

WORK, REPORTS = Path("data/start"), Path("reports/start")
PROVENANCE = "provenance.json"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seed", type=int, required=True, help="the start's seed (docs/preregistration.md)")
    parser.add_argument("--out", default="starts/inair")
    args = parser.parse_args(argv)
    if args.seed in (0, 1, 2):
        raise ConfigError("--seed: seeds 0-2 trained the earlier run's starts; the fixed start takes another")
    params = load_params()
    cache = Cache("data/cache")
    if not cache.has_in_air():
        raise ConfigError("data: the fixed start trains in air, and this data has no in-air twin")
    compute = claim_compute(params.train.device, params.train.precision, params.hardware.gpu_locks)
    train = compute.applied_to(params.train)
    loss, augment = params.start_recipe()
    cfg = params.pretrain
    run = RunConfig.from_config(train, params.model, loss, augment, args.seed, steps=cfg.steps, use_twin=True,
                                scale=resolution_scale(params.preprocess.reference_width, cache.width),
                                lr_step=cfg.lr_step)
    run = dataclasses.replace(run, keep="last", checkpoint_every=cfg.checkpoint_every, validate=True,
                              frame_ids=tuple(cfg.frame_ids))
    workers, threads, gpus = plan_stage(1, params.train.device, params.hardware)
    summary = train_ablation("start", [run], cache, WORK, Path("data/checkpoints/start"), live_dir=REPORTS / "curves",
                             summary_path=REPORTS / "train.json", extra={"compute": compute.describe()},
                             workers=workers, threads=threads, val_metrics=depth_metrics, gpus=gpus)
    trained = WORK / f"s{args.seed}"
    val = read_val_curves(REPORTS / "curves", [args.seed])[f"s{args.seed}"]
    with stage_outputs() as out:
        folder = out.dir(args.out)
        names = [*ckpt.WEIGHT_FILES, ckpt.MODEL_INFO]
        for name in names:
            shutil.copy2(trained / name, folder / name)
        provenance = {
            "what": "the fixed start: every row and seed fine-tunes from these weights (train.init_from)",
            "commit": git_commit(), "seed": args.seed,
            "data": {"raw_md5": recorded_hash("data/raw"),
                     "cache_manifest_sha256": sha256_of(cache.root / "manifest.json")},
            "recipe": {"phase": "in air, on the benchmark's twin scenes", "steps": run.steps, "lr": run.lr,
                       "lr_step": run.lr_step, "lr_gamma": run.lr_gamma, "batch_size": run.batch_size,
                       "frame_ids": list(run.frame_ids), "loss": dataclasses.asdict(loss),
                       "model": dataclasses.asdict(params.model),
                       "size": [cache.width, cache.height]},
            "sha256": {name: sha256_of(folder / name) for name in names},
            "val_abs_rel": float(val.iloc[-1]), "val_step": int(val.index[-1]),
            "machine": describe_machine(), "seconds": summary["runs"][f"s{args.seed}"].get("seconds"),
        }
        (folder / PROVENANCE).write_text(to_json(provenance))
    print(f"start: seed {args.seed}, {run.steps} steps in air, val AbsRel {provenance['val_abs_rel']:.4f} "
          f"-> {args.out}")
    print(json.dumps(provenance["sha256"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
