"""The rows' starts as the pretrain stage trains them: Monodepth2's recipe in air on the twin scenes
and, with pretrain.underwater_steps, underwater on the training frames, one start per seed, side by
side; and where runs start when there is nothing to pretrain on."""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from uwdepth.config import AugmentConfig, LossConfig, ModelConfig, PretrainConfig, TrainConfig
from uwdepth.errors import ConfigError
from uwdepth.method.train import RunConfig
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.checkpoint import start_folder

DIFFNET_WEIGHTS = "https://github.com/brandleyzhou/DIFFNet#trained-weights-on-kitti"


def imagenet_or_refuse(model: ModelConfig, refuse: bool) -> str:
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


@dataclass(frozen=True)
class StartRecipe:
    """What every phase of every seed's start shares: the settings (the starts' loss and augmentation,
    Params.start_recipe), the LVW window's scale to the training width, and the folders the runs read
    and write (the cache, their checkpoints, the curves mirrored while they train), and how the
    val split's ground truth is scored (val_metrics(gt [H,W], pred [H,W]) -> Eigen's errors)."""

    train: TrainConfig
    model: ModelConfig
    loss: LossConfig
    augment: AugmentConfig
    pretrain: PretrainConfig
    scale: float
    cache_root: Path
    work: Path
    watch: Path
    val_metrics: Callable


def phase_jobs(recipe: StartRecipe, *, name: str, steps: int, lr_step: int, use_twin: bool, weights: Path,
               curves: Path, starts: dict[int, Path | None]) -> list[tuple]:
    """One phase's training jobs, one per seed of pretrain.seeds, for runs.train_side_by_side: seed s
    trains from starts[s] and writes weights/s<s> and curves/s<s>/<name>. The start keeps its last
    weights (it is where its recipe ends, not a row's choice) and checkpoints on its own interval;
    the in-air phase reads pretrain.frame_ids, the underwater one train.frame_ids."""
    cfg, jobs = recipe.pretrain, []
    frame_ids = tuple(cfg.frame_ids if use_twin else recipe.train.frame_ids)
    for k, seed in enumerate(cfg.seeds):
        run = RunConfig.from_config(recipe.train, recipe.model, recipe.loss, recipe.augment, seed, steps=steps,
                                    use_twin=use_twin, scale=recipe.scale, lr_step=lr_step)
        run = dataclasses.replace(run, keep="last", checkpoint_every=cfg.checkpoint_every, frame_ids=frame_ids)
        jobs.append((run, recipe.cache_root, start_folder(weights, seed), recipe.work / f"s{seed}" / name,
                     start_folder(curves, seed) / name, starts[seed], k == 0, start_folder(recipe.watch, seed) / name,
                     recipe.val_metrics))
    return jobs


def copy_start(start: Path, folder: Path) -> None:
    """A start's weight files and model description, copied into folder (made here)."""
    folder.mkdir()
    for name in [*ckpt.WEIGHT_FILES, ckpt.MODEL_INFO]:
        if (start / name).exists():
            shutil.copy2(start / name, folder / name)
