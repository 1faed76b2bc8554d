"""Stage evaluate@<ablation> (or --priors): metrics of a trained ablation (every seed) on the test split."""

import argparse
import sys
from pathlib import Path

import numpy as np

from uwdepth.atomic import stage_outputs
from uwdepth.config import load_params, stage_row
from uwdepth.data import layout
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import run_cli
from uwdepth.evaluation import evaluate
from uwdepth.models import checkpoint as ckpt

START = Path("data/models/pretrain")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--ablation", help="the row to evaluate (default: the one in DVC_STAGE, evaluate@<row>)")
    group.add_argument("--priors", action="store_true", help="evaluate the non-learned baselines")
    group.add_argument("--start", action="store_true", help="evaluate the rows' starts (pretrain, one per seed)")
    args = parser.parse_args(argv)
    params = load_params()
    layout.set_max_pixels(params.data.max_pixels)
    cfg = params.eval
    name = "priors" if args.priors else "start" if args.start else stage_row(args.ablation, "evaluate")
    if not (args.priors or args.start):
        params.ablation(name)  # an existing row
    report, details = Path("reports/eval") / f"{name}.json", Path("data/eval") / name
    cache = Cache("data/cache")
    with stage_outputs() as out:
        frames_dir = out.dir(details)
        if not cache.has("test"):
            out.write_json(report, {"ablation": name, "skipped": "the data has no ground-truth test split"})
            print(f"evaluate@{name}: skipped, the data has no ground-truth test split (training-only footage)")
            return 0
        _, scenes = layout.load_dataset("data/raw")
        split = cache.split("test")
        test = evaluate.load_test_frames(scenes, split.ids, cfg.bg_scenes)
        frames = np.asarray(split.frames)
        # The average-scene map: a row of its own among the priors, and the layout scene_r looks beyond.
        mean_depth = evaluate.mean_training_depth(scenes, layout.read_split("data/splits", "train"), test[0].gt.shape)
        if args.priors:
            rows = evaluate.evaluate_priors(test, frames, mean_depth, cfg.min_depth, cfg.max_depth)
            rows |= evaluate.evaluate_zero_shot(test, frames, cfg.zero_shot, cfg.min_depth, cfg.max_depth,
                                                layout_map=mean_depth)
            evaluate.write_per_frame(frames_dir / "per_frame.csv", rows)
            out.write_json(report, {"ablation": name, "rows": {k: evaluate.without_frames(v) for k, v in rows.items()},
                                    "zero_shot_weights": {k: v for k, v in cfg.zero_shot.items() if v}})
            print("evaluate@priors: " + ", ".join(f"{k} AbsRel {v['overall']['abs_rel']:.3f}" for k, v in rows.items()))
            return 0
        # a queued experiment's GPU of its own (the priors, numpy only, take none)
        device = str(claim_compute(params.train.device, "fp32", params.hardware.gpu_locks).device)
        if args.start and not (ckpt.start_folder(START, params.pretrain.seeds[0]) / "model.json").exists():
            out.write_json(report, {"ablation": name, "skipped": "the rows start from random weights"})
            print("evaluate@start: skipped, the rows start from random weights")
            return 0
        seeds, root = (params.pretrain.seeds, START) if args.start else (params.train.seeds, Path("data/models") / name)
        folders = {f"s{seed}": ckpt.start_folder(root, seed) for seed in seeds}
        per_seed = {}
        for seed, folder in folders.items():
            net, info = ckpt.load_depth_model(folder)
            disps = evaluate.predict_disparity(net, frames, info["min_depth"], info["max_depth"], cfg.batch_size,
                                               device=device)
            np.save(frames_dir / f"disp_{seed}.npy", disps.astype(np.float16))
            per_seed[seed] = evaluate.evaluate_depths(test, None, list(disps), cfg.min_depth, cfg.max_depth,
                                                      layout_map=mean_depth)
        evaluate.write_per_frame(frames_dir / "per_frame.csv", per_seed)
        result = evaluate.seeds_report(name, per_seed)
        out.write_json(report, result)
    print(evaluate.summary_line(f"evaluate@{name}", result))


if __name__ == "__main__":
    sys.exit(run_cli(main))
