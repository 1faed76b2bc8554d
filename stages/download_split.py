"""Stage download_split: build data/raw from data.source and write the train/val/test lists."""

import sys
from pathlib import Path

from uwdepth import analysis, data, sources
from uwdepth.atomic import atomic_dir, atomic_write_json
from uwdepth.config import load_params
from uwdepth.errors import run_cli

RAW, SPLITS, DOWNLOADS, REPORT = Path("data/raw"), Path("data/splits"), Path("data/downloads"), Path("reports/data.json")


def main(argv=None):
    params = load_params()
    cfg = params.data
    with atomic_dir(RAW) as raw:
        sources.build_raw(cfg.source, cfg.synthetic, cfg.flsea, cfg.folder, raw, DOWNLOADS)
        source, scenes = data.load_dataset(raw)
        split = data.split_scenes(scenes, params.eval.test_frames, cfg.val_frames, cfg.train_only_scenes,
                                  min_train=len(params.train.frame_ids))
        summary = analysis.dataset_summary(source, scenes, split, params.preprocess.width)
        with atomic_dir(SPLITS) as split_dir:
            data.write_splits(split_dir, split)
    atomic_write_json(REPORT, summary)
    print(f"download_split: {summary['counts']} frames; ULAP-depth Pearson on test = {summary['ulap_pearson_test']}")


if __name__ == "__main__":
    sys.exit(run_cli(main))
