"""Stage train_uwnet: UW-Net's unpaired domain transfer (underwater RGB <-> RGB-D), the paper's UW-Net row."""

import sys
from pathlib import Path

import numpy as np

from uwdepth.atomic import stage_outputs, to_json
from uwdepth.config import load_params
from uwdepth.data import layout, rgbd
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import UwdepthError, run_cli
from uwdepth.method.domain_transfer import UwnetRun, train_uwnet

OUT, SUMMARY, WORK = Path("data/models/uwnet"), Path("reports/train/uwnet.json"), Path("data/checkpoints/uwnet")


def main(argv=None):
    params = load_params()
    layout.set_max_pixels(params.data.max_pixels)
    cfg = params.uwnet
    with stage_outputs() as out:
        weights = out.dir(OUT)
        if not cfg.enabled:
            info = {"enabled": False, "note": "uwnet.enabled is false: `dvc exp run -S uwnet.enabled=true` trains it"}
            (weights / "DISABLED.json").write_text(to_json(info))
            out.write_json(SUMMARY, info)
            print("train_uwnet: disabled (uwnet.enabled is false)")
            return 0
        cache = Cache("data/cache")
        train = cache.split("train")
        if cfg.rgbd.path:
            rgb, depth = rgbd.read_rgbd_folder(cfg.rgbd.path, cfg.rgbd.depth_scale, cache.width, cache.height)
            source, held_out = cfg.rgbd.path, []
        else:
            _, scenes = layout.load_dataset("data/raw")
            held_out = list(params.data.train_only_scenes)
            rgb, depth = rgbd.twin_rgbd(scenes, held_out, cache.width, cache.height)
            source = f"in-air twin of {', '.join(held_out)}"
        # Underwater frames from the other training scenes: the RGB-D set's scenes are never seen underwater.
        keep = ~np.isin(np.asarray(train.scene), [cache.scenes.index(s) for s in held_out if s in cache.scenes])
        water = np.asarray(train.frames)[keep]
        if len(water) == 0:
            raise UwdepthError("train_uwnet: no underwater training frame outside the RGB-D set's scenes")
        run = UwnetRun(steps=cfg.steps, batch_size=cfg.batch_size, lr=cfg.lr, cycle_weight=cfg.cycle_weight,
                       max_depth=cfg.max_depth, pool_size=cfg.pool_size, blocks=cfg.blocks, growth=cfg.growth,
                       head=cfg.head, seed=params.train.seeds[0], checkpoint_every=cfg.checkpoint_every)
        compute = claim_compute(params.train.device, "fp32", params.hardware.gpu_locks)
        summary = train_uwnet(run, water, rgb, depth, weights, checkpoint_dir=WORK, device=compute.device)
        out.write_json(SUMMARY, {"enabled": True, "rgbd": {"source": source, "frames": len(rgb)},
                                 "underwater_frames": len(water), "compute": compute.describe(), **summary})
    print(f"train_uwnet: {run.steps} steps on {len(water)} underwater and {len(rgb)} RGB-D frames, "
          f"{summary['frames_per_s']} frames/s")


if __name__ == "__main__":
    sys.exit(run_cli(main))
