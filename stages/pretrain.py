"""Stage pretrain: in-air self-supervised training on the twin scenes (the embedded analogue of
starting from KITTI weights), or a checked pass-through of train.init_from."""

import dataclasses
import json
import shutil
import sys
from pathlib import Path

from uwdepth import checkpoint as ckpt
from uwdepth.atomic import atomic_dir, atomic_write_json
from uwdepth.cache import Cache
from uwdepth.config import load_params
from uwdepth.errors import run_cli
from uwdepth.runs import dvclive_logger
from uwdepth.train import RunConfig, build_networks, train

OUT, LIVE = Path("data/models/pretrain"), Path("reports/train/pretrain")


def main(argv=None):
    params = load_params()
    with atomic_dir(OUT) as out:
        if params.train.init_from:
            source = Path(params.train.init_from)
            nets = build_networks(params.model)
            ckpt.load_weights(source, nets.depth, nets.pose)  # refuses a mismatching architecture here
            for name in ckpt.WEIGHT_FILES:
                shutil.copy2(source / name, out / name)
            info = {"weights": True, "from": str(source)}
        elif params.pretrain.enabled:
            # In air, Monodepth2's own recipe: alpha 0.15, no underwater additions.
            loss = dataclasses.replace(params.loss, alpha=0.15,
                                       lvw=dataclasses.replace(params.loss.lvw, enabled=False),
                                       corr=dataclasses.replace(params.loss.corr, enabled=False))
            augment = dataclasses.replace(params.augment, homomorphic=dataclasses.replace(
                params.augment.homomorphic, enabled=False))
            run = RunConfig.from_config(params.train, params.model, loss, augment, params.train.seeds[0],
                                        steps=params.pretrain.steps, use_twin=True)
            cache = Cache("data/cache")
            shutil.rmtree(LIVE, ignore_errors=True)
            live, log = dvclive_logger(LIVE, run, cache)
            summary = train(run, cache, out, Path("data/checkpoints/pretrain"), log=log)
            live.end()
            info = {"weights": True, "from": "in-air twin", **summary}
        else:
            info = {"weights": False, "from": "random initialisation"}
        (out / "INFO.json").write_text(json.dumps(info, indent=2))
    atomic_write_json(Path("reports/train/pretrain.json"), info)
    print(f"pretrain: {info['from']}")


if __name__ == "__main__":
    sys.exit(run_cli(main))
