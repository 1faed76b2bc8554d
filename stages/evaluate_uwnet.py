"""Stage evaluate_uwnet: UW-Net's depth channel on the test split, with the same metrics as every row.

UW-Net predicts depth, not disparity: its fourth output channel maps linearly onto [0, max_depth]
of the RGB-D set. For the Eigen metrics it is median-scaled per frame like every row; for BGerror
and bg_ratio its disparity is 1 / depth in metres of the RGB-D set (the paper reports UW-Net's
BGerror on its own scale too).
"""

import sys
from pathlib import Path

import numpy as np

from uwdepth.atomic import stage_outputs
from uwdepth.config import load_params
from uwdepth.data import layout
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import run_cli
from uwdepth.evaluation import evaluate
from uwdepth.method.domain_transfer import load_uwnet, predict_depth

MODEL, REPORT, DETAILS = Path("data/models/uwnet"), Path("reports/eval/uwnet.json"), Path("data/eval/uwnet")


def main(argv=None):
    params = load_params()
    layout.set_max_pixels(params.data.max_pixels)
    cfg = params.eval
    cache = Cache("data/cache")
    with stage_outputs() as out:
        frames_dir = out.dir(DETAILS)
        if not params.uwnet.enabled or not cache.has("test"):
            why = "uwnet.enabled is false" if not params.uwnet.enabled else "the data has no ground-truth test split"
            out.write_json(REPORT, {"ablation": "uwnet", "skipped": why})
            print(f"evaluate_uwnet: skipped, {why}")
            return 0
        _, scenes = layout.load_dataset("data/raw")
        split = cache.split("test")
        test = evaluate.load_test_frames(scenes, split.ids, cfg.bg_scenes)
        to_rgbd, run = load_uwnet(MODEL)
        device = claim_compute(params.train.device, "fp32", params.hardware.gpu_locks).device
        depth = predict_depth(to_rgbd, np.asarray(split.frames), run.max_depth, cfg.batch_size, device)
        disps = 1.0 / depth
        np.save(frames_dir / "disp_s0.npy", disps.astype(np.float16))
        layout_map = evaluate.mean_training_depth(scenes, layout.read_split("data/splits", "train"), test[0].gt.shape)
        result = evaluate.evaluate_depths(test, None, list(disps), cfg.min_depth, cfg.max_depth, layout_map=layout_map)
        evaluate.write_per_frame(frames_dir / "per_frame.csv", {"s0": result})
        report = evaluate.seeds_report("uwnet", {"s0": result}, convention=(
            "depth = (channel 4 + 1) / 2 * max_depth; disparity = 1 / depth (metres of the RGB-D set)"))
        out.write_json(REPORT, report)
    print(evaluate.summary_line("evaluate_uwnet", report))


if __name__ == "__main__":
    sys.exit(run_cli(main))
