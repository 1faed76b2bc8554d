"""Stage download_split: build data/raw from data.source and write the train/val/test lists."""

import os
import sys
from pathlib import Path

from uwdepth.atomic import stage_outputs
from uwdepth.config import load_params
from uwdepth.data import layout, sources, summary
from uwdepth.errors import run_cli

RAW, SPLITS, DOWNLOADS, REPORT = Path("data/raw"), Path("data/splits"), Path("data/downloads"), Path("reports/data.json")


def main(argv=None):
    params = load_params()
    layout.set_max_pixels(params.data.max_pixels)
    cfg = params.data
    train_size = (params.preprocess.width, params.preprocess.height)
    with stage_outputs() as out:
        raw = out.dir(RAW)
        motion = sources.build_raw(cfg.source, cfg.synthetic, cfg.flsea, cfg.folder, raw, download_dir=DOWNLOADS,
                                   train_size=train_size, target_px=cfg.motion_target_px,
                                   workers=len(os.sched_getaffinity(0)), embedded_twin=cfg.embedded_twin)
        source, scenes = layout.load_dataset(raw)
        split = layout.split_scenes(scenes, params.eval.test_frames, cfg.val_frames, cfg.train_only_scenes,
                                    min_train=len(params.train.frame_ids), holdout=cfg.folder.holdout,
                                    max_offset=max(abs(o) for o in params.train.frame_ids))
        stats = summary.dataset_summary(source, scenes, split, params.preprocess.width)
        if motion:
            stats["frame_gap" if cfg.source == "folder" else "frame_step"] = motion
        layout.write_splits(out.dir(SPLITS), split)
        out.write_json(REPORT, stats)
    kind = "frame gap" if cfg.source == "folder" else "frame step"
    steps = "".join(f"; {name}: {kind} {m['chosen']} ({m['flow_px_by_step'][str(m['chosen'])]} px)"
                    for name, m in motion.items())
    print(f"download_split: {stats['counts']} frames; ULAP-depth Pearson on test = {stats['ulap_pearson_test']}{steps}")


if __name__ == "__main__":
    sys.exit(run_cli(main))
