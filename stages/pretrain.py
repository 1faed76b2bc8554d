"""Stage pretrain: the start every row shares. Monodepth2's recipe in air on the benchmark's twin
scenes (the embedded analogue of KITTI weights; rendered beside FLSea or footage with
data.embedded_twin), then, with pretrain.underwater_steps, underwater on the training frames; or
train.init_from's published weights, checked, as the start."""

import dataclasses
import shutil
import sys
from pathlib import Path

from uwdepth.atomic import stage_outputs, to_json
from uwdepth.config import HomomorphicConfig, LossConfig, load_params, resolution_scale
from uwdepth.data.cache import Cache
from uwdepth.errors import ConfigError, run_cli
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.method.runs import remove_watch, train_logged
from uwdepth.method.train import RunConfig
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import build_networks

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
    cfg = params.pretrain
    cache = Cache("data/cache")
    # Monodepth2's own recipe in both phases: alpha 0.15, no underwater additions (their settings at
    # defaults, so that changing them does not invalidate the shared start).
    loss = LossConfig(alpha=0.15, smoothness=params.loss.smoothness, automask=params.loss.automask)
    augment = dataclasses.replace(params.augment, homomorphic=HomomorphicConfig())
    scale = resolution_scale(params.preprocess.reference_width, cache.width)

    def phase(steps: int, lr_step: int, use_twin: bool) -> RunConfig:
        run = RunConfig.from_config(params.train, params.model, loss, augment, params.train.seeds[0], steps=steps,
                                    use_twin=use_twin, scale=scale, lr_step=lr_step)
        return dataclasses.replace(run, keep="last")  # the shared start is where its recipe ends, not a row's choice

    with stage_outputs() as out:
        weights, curves = out.dir(OUT), out.dir(LIVE)
        info, start = {"phases": {}}, None
        if params.train.init_from:
            source = Path(params.train.init_from)
            nets = build_networks(params.model)
            ckpt.load_weights(source, nets.depth, nets.pose)  # refuses a mismatching architecture here
            start, info["from"] = source, str(source)
        elif not cfg.enabled or not cache.has_in_air():
            info["from"] = imagenet_or_refuse(params.model, refuse=cfg.enabled)
        else:
            air = WORK / "air" / "weights"
            info["phases"]["in_air"] = train_logged(phase(cfg.steps, cfg.lr_step, True), cache, air, WORK / "air",
                                                    curves / "in_air", None, watch=WATCH / "in_air",
                                                    val_metrics=depth_metrics)
            own = cache.manifest["splits"]["train"]["twin"]
            start, info["from"] = air, "in-air twin" if own else "the benchmark's in-air twin, rendered beside the data"
        if cfg.enabled and cfg.underwater_steps:
            info["phases"]["underwater"] = train_logged(phase(cfg.underwater_steps, cfg.underwater_lr_step, False),
                                                        cache, weights, WORK / "underwater", curves / "underwater", start,
                                                        watch=WATCH / "underwater", val_metrics=depth_metrics)
            info["from"] += ", then underwater with Monodepth2's recipe"
        elif start is not None:
            for name in [*ckpt.WEIGHT_FILES, ckpt.MODEL_INFO]:
                if (start / name).exists():
                    shutil.copy2(start / name, weights / name)
        info["weights"] = start is not None or bool(cfg.enabled and cfg.underwater_steps)
        # Only what decides the start goes beside the weights (timings would change the folder's hash).
        (weights / "INFO.json").write_text(to_json({"weights": info["weights"], "from": info["from"]}))
        out.write_json(SUMMARY, info)
    remove_watch(WATCH)
    print(f"pretrain: {info['from']}")


if __name__ == "__main__":
    sys.exit(run_cli(main))
