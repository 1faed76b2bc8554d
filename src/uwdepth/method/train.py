"""Self-supervised training: batches from the cache, the view-synthesis step, and the loop.

The loop is a plain function over small pieces (:class:`Batcher`,
:func:`training_losses`, checkpoint helpers), not a trainer class: each piece is
testable on its own. Every random draw of step k comes from generators seeded by
(seed, k), so a run resumed from a checkpoint continues exactly as an
uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from uwdepth import codebase
from uwdepth.config import AugmentConfig, LossConfig, ModelConfig, TrainConfig, loss_at_resolution
from uwdepth.data import augment as aug
from uwdepth.data.cache import Cache, SplitCache
from uwdepth.data.layout import training_targets
from uwdepth.data.prefetch import BatchPrefetcher
from uwdepth.device import AUTOCAST, make_deterministic, resolve_precision, select_device
from uwdepth.errors import UwdepthError
from uwdepth.method.geometry import backproject, pose_from_parameters, project
from uwdepth.method.lanes import NetworkLanes, backward_networks, forward_networks, lanes_for
from uwdepth.method.loop import Checkpoint, Schedule, resumable_loop, rounded
from uwdepth.method.losses import self_supervised_loss
from uwdepth.method.validation import KeptWeights, ValSet, validation_pass
from uwdepth.models import DepthNet, disp_to_depth
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import SCALES, Networks, build_networks, imagenet_start, model_info

_TRAIN = TrainConfig()  # a run's defaults are the params' defaults


@dataclass(frozen=True)
class RunConfig:
    """Everything one training run needs; built by a stage from the validated params.

    loss: the row's loss with its pixel parameters at the training resolution (see from_config)."""

    model: ModelConfig
    loss: LossConfig
    augment: AugmentConfig
    frame_ids: tuple[int, ...] = tuple(_TRAIN.frame_ids)
    steps: int = _TRAIN.steps
    batch_size: int = _TRAIN.batch_size
    lr: float = _TRAIN.lr
    lr_step: int = _TRAIN.lr_step
    lr_gamma: float = _TRAIN.lr_gamma
    seed: int = 0
    use_twin: bool = False
    checkpoint_every: int = _TRAIN.checkpoint_every
    log_every: int = _TRAIN.log_every
    device: str = _TRAIN.device
    precision: str = _TRAIN.precision
    validate: bool = _TRAIN.validate
    keep: str = _TRAIN.keep

    @classmethod
    def from_config(cls, train: TrainConfig, model: ModelConfig, loss: LossConfig, augment: AugmentConfig, seed: int,
                    *, steps: int | None = None, use_twin: bool = False, scale: float = 1.0,
                    lr_step: int | None = None) -> "RunConfig":
        """Assemble a run from the validated sections. scale: training width / the reference width the
        paper's pixel parameters refer to, applied here and only here; steps, lr_step: a phase's own
        schedule instead of train.steps and train.lr_step."""
        return cls(model=model, loss=loss_at_resolution(loss, scale), augment=augment,
                   frame_ids=tuple(train.frame_ids), steps=steps or train.steps, batch_size=train.batch_size,
                   lr=train.lr, lr_step=lr_step or train.lr_step, lr_gamma=train.lr_gamma, seed=seed, use_twin=use_twin,
                   checkpoint_every=train.checkpoint_every, log_every=train.log_every, device=train.device,
                   precision=train.precision, validate=train.validate, keep=train.keep)

    def fingerprint(self, data_id: str) -> str:
        """Identifies what a checkpoint was trained for: resuming under another config is refused."""
        text = json.dumps(dataclasses.asdict(self), sort_keys=True, default=str) + data_id
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- batches
# The kinds of random draw, one stream each (0 is the batch order, Batcher.indices).
STREAM_FLIP, STREAM_JITTER, STREAM_HOMOMORPHIC = 2, 3, 4


class Batcher:
    """Assembles training batches from a cache split, deterministically per step. in_air: the split's
    frames are in air (the starts' first phase), which the homomorphic filter never touches.

    A batch is a dict of tensors: ``inputs`` [B,F,3,H,W] (what the networks see,
    possibly homomorphic-filtered), ``targets`` [B,F,3,H,W] (what the loss compares),
    ``prior`` [B,1,H,W] (ULAP of the un-augmented target), ``K`` and ``inv_K`` [B,4,4].
    """

    def __init__(self, split: SplitCache, Ks: dict[int, np.ndarray], frame_ids: tuple[int, ...],
                 augment: AugmentConfig, in_air: bool = False, *, gaps: dict[str, int] | None = None) -> None:
        self.split = split
        self.images = split.frames
        self.samples = np.asarray(training_targets(split.ids, list(frame_ids[1:]), gaps), dtype=np.int64)
        if len(self.samples) == 0:
            raise UwdepthError("no training frame has all its temporal neighbours "
                               f"{list(frame_ids[1:])} in the same scene and split")
        self.augment = augment
        self.homomorphic = augment.homomorphic if augment.homomorphic.enabled and not in_air else None
        if (self.homomorphic is not None and self.homomorphic.apply_to == "input_and_target"
                and split.homomorphic is None):
            raise UwdepthError("augment.homomorphic.apply_to is input_and_target but the cache has no filtered "
                               "copies; re-run preprocess with augment.homomorphic.variants >= 1")
        h, w = self.images.shape[1:3]
        self.width = w
        self.K = np.zeros((len(split.scene), 4, 4), np.float32)
        for k, scene in enumerate(split.scene):
            self.K[k, :3, :3] = Ks[int(scene)]
            self.K[k, 3, 3] = 1

    def __len__(self) -> int:
        return len(self.samples)

    def indices(self, step: int, batch_size: int, seed: int) -> np.ndarray:
        """Sample rows for step (without replacement within a batch). Returns [B]."""
        rng = np.random.default_rng([seed, step, 0])
        return rng.choice(len(self.samples), size=batch_size, replace=batch_size > len(self.samples))

    def batch(self, step: int, batch_size: int, seed: int, rows: np.ndarray | None = None, rank: int = 0) -> dict:
        """The batch of ``step``. Each kind of random draw has its own stream, seeded by (seed, step, kind,
        rank): a row that turns one augmentation on leaves every other draw, and the batch order, as
        they are in the row it is compared with."""
        def stream(kind: int) -> np.random.Generator:
            return np.random.default_rng([seed, step, kind, rank])

        if rows is None:
            rows = self.indices(step, batch_size, seed)
        frames = self.samples[rows]  # [B,F] frame indices
        targets = self.images[frames.reshape(-1)].reshape(*frames.shape, *self.images.shape[1:])
        inputs = targets
        hom = self.homomorphic
        if hom is not None and hom.apply_to == "input_and_target":
            # The authors' code: every frame filtered on its own, loss targets included (cached copies).
            V = self.split.homomorphic.shape[0]
            rng = stream(STREAM_HOMOMORPHIC)
            choice = rng.integers(0, V, size=frames.shape)
            use = rng.random(frames.shape) < hom.p
            filtered = self.split.homomorphic[choice.reshape(-1), frames.reshape(-1)].reshape(targets.shape)
            inputs = targets = np.where(use[..., None, None, None], filtered, targets)
        elif hom is not None:
            # The paper: one cutoff per sample, shared by its frames, on the network input only.
            rng = stream(STREAM_HOMOMORPHIC)
            cutoffs = aug.draw_cutoffs(rng, len(rows), hom.variant, tuple(hom.cutoff_range))
            cutoffs = np.where(rng.random(len(rows)) < hom.p, cutoffs, 0.0)
            flat = targets.reshape(-1, *targets.shape[2:])
            inputs = aug.homomorphic_filter_batch(flat, np.repeat(cutoffs, frames.shape[1]), hom.order,
                                                  hom.variant).reshape(targets.shape)
        prior = np.asarray(self.split.prior[frames[:, 0]], dtype=np.float32)[:, None]
        K = self.K[frames[:, 0]].copy()
        if self.augment.flip:
            flip = stream(STREAM_FLIP).random(len(rows)) < 0.5
            inputs = np.where(flip[:, None, None, None, None], inputs[:, :, :, ::-1], inputs)
            targets = np.where(flip[:, None, None, None, None], targets[:, :, :, ::-1], targets)
            prior = np.where(flip[:, None, None, None], prior[..., ::-1], prior)
            K[flip, 0, 2] = (self.width - 1) - K[flip, 0, 2]  # mirror the principal point too

        def to_tensor(x):
            return torch.from_numpy(np.ascontiguousarray(x)).permute(0, 1, 4, 2, 3).float().div_(255.0)

        targets_t = to_tensor(targets)
        inputs_t = targets_t if inputs is targets else to_tensor(inputs)
        if self.augment.color_jitter:  # network input only, as Monodepth2
            jitter_seed = int(stream(STREAM_JITTER).integers(2**31))
            inputs_t = aug.color_jitter(inputs_t, torch.Generator().manual_seed(jitter_seed))
        K_t = torch.from_numpy(K)
        return {"inputs": inputs_t, "targets": targets_t, "prior": torch.from_numpy(np.ascontiguousarray(prior)),
                "K": K_t, "inv_K": torch.linalg.inv(K_t)}


# ---------------------------------------------------------------- the step
def _upcast(t: torch.Tensor) -> torch.Tensor:
    """An autocast output in fp32 for the geometry and the loss (float32 and float64 as they are)."""
    return t.float() if t.dtype in (torch.float16, torch.bfloat16) else t


def predict_poses(pose_net: torch.nn.Module, inputs: torch.Tensor, frame_ids: tuple[int, ...]) -> list[torch.Tensor]:
    """Target-to-source transforms for every source.

    inputs: [B,F,3,H,W] with frame 0 the target. Returns F-1 tensors [B,4,4].
    Pairs are ordered in time (earlier frame first) and the result inverted for
    earlier sources, as Monodepth2 does. Every source's pairs go through the pose
    net in one call, each batch of B keeping its own batch-norm statistics: the
    same computation as one call per source (Monodepth2's), fewer and larger
    convolutions.
    """
    B, target = inputs.shape[0], inputs[:, 0]
    sources = list(enumerate(frame_ids[1:], start=1))
    pairs = [torch.cat([inputs[:, j], target], 1) if fid < 0 else torch.cat([target, inputs[:, j]], 1)
             for j, fid in sources]
    axis_angle, translation = pose_net(torch.cat(pairs), pairs=len(pairs))
    return [pose_from_parameters(_upcast(axis_angle[k * B:(k + 1) * B]), _upcast(translation[k * B:(k + 1) * B]),
                                 invert=fid < 0) for k, (_, fid) in enumerate(sources)]


def training_losses(depth_net: torch.nn.Module, pose_net: torch.nn.Module, batch: dict, loss: LossConfig,
                    model: ModelConfig, *, frame_ids: tuple[int, ...], noise_generator: torch.Generator | None = None,
                    autocast: bool | torch.dtype | None = False, loss_fn: Callable[..., dict] = self_supervised_loss,
                    lanes: NetworkLanes | None = None) -> dict[str, torch.Tensor]:
    """One self-supervised step's loss terms for a batch (see :class:`Batcher`).

    autocast: the networks' autocast type (True: bf16; False or None: none). The loss is computed in
    fp32 whatever the networks ran in.

    All scales and sources are warped in a single ``grid_sample`` call: the
    lower-scale disparities are upsampled to full resolution first (Monodepth2).
    loss_fn: :func:`self_supervised_loss` or a compiled copy of it (the benchmark's lever).
    lanes: run the two networks side by side (CPU, no autocast); the step's backward is then
    ``backward_networks(lanes, loss)`` (:mod:`uwdepth.method.lanes`).
    """
    inputs, targets = batch["inputs"], batch["targets"]
    B, Fn, _, H, W = inputs.shape
    S, n_src = len(SCALES), Fn - 1
    if lanes is not None and autocast:
        raise ValueError("network lanes run without autocast (it does not carry into their threads)")
    dtype = autocast if isinstance(autocast, torch.dtype) else torch.bfloat16
    with torch.autocast(inputs.device.type, dtype=dtype, enabled=bool(autocast)):
        outputs, poses = forward_networks(lanes, lambda: depth_net(inputs[:, 0]),
                                          lambda: predict_poses(pose_net, inputs, frame_ids))
    disps = [_upcast(outputs[("disp", s)]) for s in SCALES]
    full = torch.cat([d if d.shape[-2:] == (H, W) else
                      F.interpolate(d, size=(H, W), mode="bilinear", align_corners=False) for d in disps])
    _, depth = disp_to_depth(full, model.min_depth, model.max_depth)  # [S*B,1,H,W]
    points = backproject(depth, batch["inv_K"].repeat(S, 1, 1))
    K_rep = batch["K"].repeat(S, 1, 1)
    grids = torch.cat([project(points, K_rep, T.repeat(S, 1, 1), H, W) for T in poses])
    sources = targets[:, 1:].transpose(0, 1)  # [F-1,B,3,H,W]
    source_rep = sources.unsqueeze(1).expand(n_src, S, B, 3, H, W).reshape(n_src * S * B, 3, H, W)
    warped = F.grid_sample(source_rep, grids, mode="bilinear", padding_mode="border", align_corners=True)
    warped = warped.reshape(n_src, S, B, 3, H, W).transpose(0, 1)
    noise = None
    if loss.automask:
        noise = torch.randn((n_src, B, 1, H, W), generator=noise_generator).to(targets.device) * 1e-5
    return loss_fn(warped, sources, targets[:, 0], disps, depth[:B], prior=batch["prior"], config=loss, noise=noise)


# ---------------------------------------------------------------- the loop
# fp16's gradient scaler halves its scale at every overflow; below this the gradients are non-finite
# unscaled, which no scale mends.
MIN_LOSS_SCALE = 1.0

# How long a rank waits for the others at a collective before the run fails (not NCCL's ten minutes
# of silence per hang): a checkpoint or a validation pass on rank 0 can take a while at 640x480.
COLLECTIVE_TIMEOUT_S = 1800


def _distributed(device: torch.device) -> tuple[torch.device, int, int]:
    """(this rank's device, rank, world size) under torchrun; (device, 0, 1) otherwise. A CUDA rank
    takes its LOCAL_RANK's GPU before the group is made, so NCCL binds to it; NCCL only for a CUDA
    run: it cannot carry CPU tensors, so a CPU run on a host with GPUs takes gloo."""
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) <= 1:
        return device, 0, 1
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        torch.cuda.set_device(device)  # NCCL's collectives run on the current device: this rank's own
    if not dist.is_initialized():
        import datetime

        timeout = datetime.timedelta(seconds=COLLECTIVE_TIMEOUT_S)
        if device.type == "cuda":
            dist.init_process_group("nccl", timeout=timeout, device_id=device)
        else:
            dist.init_process_group("gloo", timeout=timeout)
        import atexit

        atexit.register(dist.destroy_process_group)  # NCCL warns at exit about a group left open
    return device, dist.get_rank(), dist.get_world_size()


def train(run: RunConfig, cache: Cache, out_dir: Path, checkpoint_dir: Path, init_from: Path | None = None,
          *, log: Callable[[int, dict, DepthNet], None] | None = None, progress: bool = True,
          networks: "Networks | None" = None, on_start: Callable[[int], None] | None = None,
          val_metrics: Callable[[np.ndarray, np.ndarray], dict] | None = None) -> dict:
    """Train depth and pose networks; write published-format weights to out_dir.

    Resumes from checkpoint_dir/state.pt when it was written for the same run and data.
    on_start(step) is told the step training starts from (0, or the resumed checkpoint's).
    log(step, metrics, depth_net) receives the loss terms, lr and frames/s every run.log_every steps,
    and the validation scores ("val/<name>") every run.checkpoint_every steps when run.validate and
    the cache has a val split; val_metrics(gt [H,W], pred [H,W]) -> Eigen's errors scores its
    ground truth. run.keep chooses the weights written: the last, or the best on val.
    networks: train these (e.g. to inspect them afterwards) instead of fresh ones.
    Returns a summary dict (final loss terms, last val scores, kept weights, frames/s, steps, resumed_from).
    """
    device, rank, world = _distributed(select_device(run.device))
    precision = resolve_precision(run.precision, device)
    make_deterministic(device, precision)
    opt = _Optimisation.build(run, device, world, init_from, networks, precision=precision)
    nets = opt.nets
    Ks = {i: cache.K(i) for i in range(len(cache.scenes))}
    batcher = Batcher(cache.in_air() if run.use_twin else cache.split("train"), Ks, run.frame_ids, run.augment,
                      in_air=run.use_twin, gaps=cache.frame_gaps())
    checkpoint = Checkpoint(checkpoint_dir / ckpt.STATE_FILE, _run_fingerprint(run, cache, init_from, world),
                            writes=rank == 0)
    autocast = AUTOCAST[precision]
    per_rank = max(1, run.batch_size // world)
    main = rank == 0
    kept = KeptWeights(run.keep)
    val = _val_split_set(run, cache, device) if main else None
    validate = None if val is None else partial(_validate, nets=nets, val=val, run=run, autocast=autocast,
                                                val_metrics=val_metrics, kept=kept)
    start_scores: dict = {}

    def starting(step: int) -> None:
        # Where the val split has no ground truth, the start is scored too: a candidate for
        # keep: best, and what the report compares the kept weights with.
        if validate is not None and step == 0 and val.depth is None:
            start_scores.update(validate(0))
        if on_start is not None:
            on_start(step)

    def build_batch(step: int) -> dict:
        rows = batcher.indices(step, per_rank * world, run.seed)[rank * per_rank:(rank + 1) * per_rank]
        return batcher.batch(step, per_rank, run.seed, rows, rank)

    batches = BatchPrefetcher(build_batch, device)

    def step_fn(step: int, lanes: NetworkLanes | None) -> dict:
        batch = batches.get(step)
        noise = torch.Generator().manual_seed(hash((run.seed, step)) & 0x7FFFFFFF)
        out = training_losses(opt.depth_model, opt.pose_model, batch, run.loss, run.model, frame_ids=run.frame_ids,
                              noise_generator=noise,
                              autocast=autocast, lanes=lanes)
        checkpoint.guard(step, _all_ranks_finite(out["loss"], world), "loss", out)
        opt.optimizer.zero_grad(set_to_none=True)
        backward_networks(lanes, opt.scaler.scale(out["loss"]))
        opt.step(step, checkpoint, out)
        return {k: v.detach() for k, v in out.items()}

    def log_step(step: int, metrics: dict) -> None:
        log(step, {**metrics, "lr": opt.optimizer.param_groups[0]["lr"]}, nets.depth)

    state = _Resumable(opt, kept, start_scores)
    with lanes_for(device, run.model, world) as lanes, batches:  # the networks side by side where that pays
        schedule = Schedule(run.steps, run.checkpoint_every, run.log_every, per_rank * world)
        summary = resumable_loop(partial(step_fn, lanes=lanes), schedule, checkpoint, state.snapshot, state.restore,
                                 log=log_step if log is not None and main else None,
                                 on_start=starting if main else None,
                                 progress=progress and main, validate=validate)
    if main:
        _publish(run, cache, nets, kept, summary, start_scores=start_scores, out_dir=out_dir)
    if world > 1:
        dist.barrier()  # the weights are written before any rank goes on (a next phase starts from them)
    return {**summary, "world_size": world, "device": str(device), "precision": precision}


@dataclass
class _Resumable:
    """What a checkpoint holds beside the step: the networks and their optimizer, keep: best's
    candidate, and the start's val scores."""

    opt: "_Optimisation"
    kept: KeptWeights
    start_scores: dict

    def snapshot(self) -> dict:
        return {**self.opt.snapshot(), **self.kept.state(), "start_val": self.start_scores}

    def restore(self, state: dict) -> None:
        self.opt.restore(state)
        self.kept.restore(state)
        self.start_scores.update(state.get("start_val") or {})


def _run_fingerprint(run: RunConfig, cache: Cache, init_from: Path | None, world: int) -> str:
    """What a checkpoint must have been written for to be resumed: the run, the data, the code, the
    start and the number of ranks."""
    gaps = cache.frame_gaps()  # the same frames at another gap are other training data
    return run.fingerprint(json.dumps(cache.manifest["files"], sort_keys=True) + _code_fingerprint()
                           + (json.dumps(gaps, sort_keys=True) if gaps else "")
                           + (_folder_fingerprint(init_from) if init_from is not None else "")
                           + (f"ranks{world}" if world > 1 else ""))  # rank-split batches: another run


def _val_split_set(run: RunConfig, cache: Cache, device: torch.device) -> ValSet | None:
    """The val split as validation reads it, or None where the run does not validate or has no val split.
    Without ground truth, its loss batches are at least five blocks (the label-free interval's)."""
    if not (run.validate and cache.has("val")):
        return None
    split = cache.split("val")
    return val_set(split, {i: cache.K(i) for i in range(len(cache.scenes))}, run, device,
                   gaps=cache.frame_gaps(), blocks=5 if split.depth is None else None)


def _validate(step: int, *, nets: Networks, val: ValSet, run: RunConfig, autocast, val_metrics,
              kept: KeptWeights) -> dict:
    """One validation pass at step; its scores are offered to keep: best."""
    scores = validation_pass(nets.depth, nets.pose, val, partial(_val_loss, run=run, autocast=autocast),
                             partial(_to_depth, model=run.model), metrics=val_metrics,
                             label_free=partial(_label_free_error, run=run, autocast=autocast))
    kept.offer(step, scores, nets.depth, nets.pose)
    return scores


def _publish(run: RunConfig, cache: Cache, nets: Networks, kept: KeptWeights, summary: dict, *, start_scores: dict,
             out_dir: Path) -> None:
    """Write the kept weights to out_dir in the published format, and note them in summary."""
    summary["kept"] = kept.apply(nets.depth, nets.pose, run.steps)
    if start_scores:
        summary["start_val"] = rounded(start_scores)
    # The first scene's camera at training resolution: what predict falls back on.
    info = model_info(run.model, cache.height, cache.width, cache.manifest["intrinsics"][cache.scenes[0]])
    ckpt.save_weights(out_dir, nets.depth.cpu(), nets.pose.cpu(), info)


def val_set(split: SplitCache, Ks: dict[int, np.ndarray], run: RunConfig, device: torch.device,
            batch_size: int = 16, *, gaps: dict[str, int] | None = None, blocks: int | None = None) -> ValSet:
    """The val split as a validation pass reads it: every target with its neighbours in loss batches
    of consecutive targets (``blocks``: at least that many batches where there are that many targets,
    the blocks an interval is taken over), un-augmented (no flip, jitter or filter: the pass draws
    nothing), and every frame for Eigen's errors."""
    plain = AugmentConfig(color_jitter=False, flip=False)
    batches = []
    try:
        batcher = Batcher(split, Ks, run.frame_ids, plain, gaps=gaps)
        size = batch_size if blocks is None else max(1, min(batch_size, math.ceil(len(batcher) / blocks)))
        for start in range(0, len(batcher), size):
            rows = np.arange(start, min(start + size, len(batcher)))
            batches.append(batcher.batch(0, len(rows), 0, rows))
    except UwdepthError:
        pass  # no val frame has all its neighbours: Eigen's errors only
    frames = torch.from_numpy(np.array(split.frames)).permute(0, 3, 1, 2).float().div_(255.0)
    return ValSet(batches, frames, None if split.depth is None else np.asarray(split.depth), device)


def _val_loss(depth_net: torch.nn.Module, pose_net: torch.nn.Module, batch: dict, run: RunConfig,
              autocast: bool) -> torch.Tensor:
    noise = torch.Generator().manual_seed(0)  # automasking's tie-break, the same every pass
    return training_losses(depth_net, pose_net, batch, run.loss, run.model, frame_ids=run.frame_ids,
                           noise_generator=noise, autocast=autocast)["loss"]


# The label-free score, the same for every row and the start: Monodepth2's photometric error
# (0.15 L1 + 0.85 SSIM, the smaller over the sources), without smoothness, automasking, LVW or L_corr.
LABEL_FREE_LOSS = LossConfig(alpha=0.15, smoothness=0.0)


def _label_free_error(depth_net: torch.nn.Module, pose_net: torch.nn.Module, batch: dict, run: RunConfig,
                      autocast: bool) -> torch.Tensor:
    noise = torch.Generator().manual_seed(0)
    return training_losses(depth_net, pose_net, batch, LABEL_FREE_LOSS, run.model, frame_ids=run.frame_ids,
                           noise_generator=noise,
                           autocast=autocast)["loss"]


def _to_depth(disp: torch.Tensor, model: ModelConfig) -> torch.Tensor:
    return disp_to_depth(disp, model.min_depth, model.max_depth)[1]


@dataclass
class _Optimisation:
    """The networks a run trains (DDP-wrapped under torchrun), their Adam and its step schedule."""

    nets: Networks
    depth_model: torch.nn.Module
    pose_model: torch.nn.Module
    params: list
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler  # enabled for fp16 only: a pass-through otherwise

    @classmethod
    def build(cls, run: RunConfig, device: torch.device, world: int, init_from: Path | None,
              networks: Networks | None, *, precision: str = "fp32") -> "_Optimisation":
        torch.manual_seed(run.seed)
        nets = networks or build_networks(run.model)
        if init_from is not None:
            ckpt.load_weights(init_from, nets.depth, nets.pose)
        elif networks is None:
            imagenet_start(nets, run.model)  # model.pretrained: ImageNet encoders where nothing else starts them
        # channels_last: the convolutions' forward and backward run faster in oneDNN and cuDNN
        # (reports/bench.md, the levers); the weights saved are the same numbers.
        nets.depth.to(device, memory_format=torch.channels_last).train()
        nets.pose.to(device, memory_format=torch.channels_last).train()
        depth_model, pose_model = nets.depth, nets.pose
        if world > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP

            depth_model, pose_model = DDP(nets.depth), DDP(nets.pose)
        params = list(nets.depth.parameters()) + list(nets.pose.parameters())
        optimizer = torch.optim.Adam(params, lr=run.lr)
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=run.lr_step, gamma=run.lr_gamma)
        scaler = torch.amp.GradScaler(device.type, enabled=precision == "fp16")
        return cls(nets, depth_model, pose_model, params, optimizer, scheduler, scaler)

    def step(self, step: int, checkpoint: Checkpoint, out: dict) -> None:
        """Adam's step on the gradients backward left, and the rate's schedule; stops the run
        (checkpoint.guard) on non-finite gradients. Under fp16 the scaler skips a step whose
        gradients overflowed, and the rate then stays as it was."""
        self.scaler.unscale_(self.optimizer)
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, float("inf"))
        if not self.scaler.is_enabled():
            checkpoint.guard(step, bool(torch.isfinite(grad_norm)), "gradients", out)
            self.optimizer.step()
            self.scheduler.step()
            return
        scale = self.scaler.get_scale()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        if self.scaler.get_scale() >= scale:
            self.scheduler.step()
        # gradients that overflow even unscaled are not an fp16 overflow but non-finite: stop, as fp32 does
        checkpoint.guard(step, self.scaler.get_scale() >= MIN_LOSS_SCALE, "gradients at every fp16 loss scale", out)

    def snapshot(self) -> dict:
        """What a checkpoint holds of the run beside its step."""
        state = {"depth": self.nets.depth.state_dict(), "pose": self.nets.pose.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict()}
        return {**state, "scaler": self.scaler.state_dict()} if self.scaler.is_enabled() else state

    def restore(self, state: dict) -> None:
        self.nets.depth.load_state_dict(state["depth"])
        self.nets.pose.load_state_dict(state["pose"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if self.scaler.is_enabled() and "scaler" in state:
            self.scaler.load_state_dict(state["scaler"])


def _all_ranks_finite(loss: torch.Tensor, world: int) -> bool:
    # Every rank must stop together, or the others would wait in the gradient all-reduce forever.
    finite = torch.isfinite(loss.detach()).float().reshape(1)
    if world > 1:
        dist.all_reduce(finite, op=dist.ReduceOp.MIN)
    return bool(finite.item())


def _code_fingerprint() -> str:
    """Hash of the code that decides what training computes (this module and everything it imports):
    a checkpoint written by other code is not resumed."""
    here = Path(__file__)
    return codebase.code_fingerprint(codebase.import_closure(here) | {here})


def _folder_fingerprint(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(Path(folder).glob("*.pth")):
        digest.update(path.read_bytes())
    return digest.hexdigest()
