"""Quality parity with the original code (`make parity`): the baseline recipe trained by Monodepth2's
own ``Trainer.process_batch`` and by uwdepth's trainer, on the same batches, from the same initial
weights, for the same steps, then scored by the same evaluation as the pipeline's evaluate stage.

Both sides train Monodepth2's full-width ResNet-18 depth and separate pose networks (the only width
Monodepth2 builds) with its loss: 0.85 SSIM + 0.15 L1, edge-aware smoothness 1e-3, no automasking
(the baseline row's setting here), Adam at a constant learning rate. Monodepth2 runs as it is: its
warp normalises pixel coordinates by (W - 1), as for align_corners=True, but calls grid_sample
without the flag, which torch >= 1.3 reads as False, so it samples up to half a pixel off; on one
batch that alone makes its loss differ from uwdepth's (tests/test_parity.py), and the comparison
includes it. Per seed s: both start from the
same random weights drawn with seed s and read batch k of seed s at step k, with its flips and colour
jitter. The difference (uwdepth - Monodepth2) in AbsRel and scene_r comes with a 95 % t interval over
the seeds, the training run being the unit. Needs the pipeline's data/cache, data/raw and data/splits.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from uwdepth.atomic import atomic_write_text, to_json
from uwdepth.config import AugmentConfig, LossConfig, ModelConfig
from uwdepth.data import layout
from uwdepth.data.cache import Cache
from uwdepth.errors import UwdepthError, run_cli
from uwdepth.evaluation import evaluate
from uwdepth.evaluation.claims import run_level_interval
from uwdepth.machine import describe_machine
from uwdepth.method.geometry import rotation_from_axis_angle
from uwdepth.method.train import Batcher, RunConfig, train, training_losses
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import build_networks, model_info
from uwdepth.tools.bench.monodepth2 import monodepth2_imports

FULL_WIDTH = ModelConfig(width=1.0, pose_width=1.0)
FLOAT64_STEPS = 20  # the lockstep steps run again in float64, with the unit axis
SCALES = (0, 1, 2, 3)


def baseline_run(seed: int, steps: int, batch_size: int, lr: float) -> RunConfig:
    """The baseline recipe at full width: alpha 0.15, no automasking, the default augmentation."""
    monodepth2_loss = LossConfig(alpha=0.15, smoothness=1e-3, automask=False)  # its defaults
    return RunConfig(model=FULL_WIDTH, loss=monodepth2_loss, augment=AugmentConfig(),
                     steps=steps, batch_size=batch_size, lr=lr, lr_step=steps, seed=seed, checkpoint_every=steps,
                     log_every=max(1, steps // 10), device="cpu", validate=False, keep="last")


def initial_weights(run: RunConfig, cache: Cache, folder: Path) -> Path:
    """The random start both sides train from, drawn with the run's seed, in Monodepth2's files."""
    torch.manual_seed(run.seed)
    nets = build_networks(run.model)
    ckpt.save_weights(folder, nets.depth, nets.pose, model_info(run.model, cache.height, cache.width))
    return folder


def _load_into(module: nn.Module, path: Path) -> None:
    """A Monodepth2-format state dict into Monodepth2's own module; only torchvision's unused
    classifier may be left as it is."""
    state = {k: v for k, v in torch.load(path, map_location="cpu").items() if k not in ckpt.EXTRA_KEYS}
    missing, unexpected = module.load_state_dict(state, strict=False)
    if unexpected or set(missing) - set(ckpt.CLASSIFIER_KEYS):
        raise UwdepthError(f"{path}: does not load into Monodepth2's network (missing {missing[:3]}, "
                           f"unexpected {unexpected[:3]})")


def monodepth2_trainer(trainer_module, run: RunConfig, height: int, width: int, init: Path):
    """Monodepth2's Trainer, assembled without its __init__ (which opens KITTI), with the options of a
    monocular separate_resnet run and the baseline's loss, its networks loaded from init."""
    import layers
    import networks

    opt = argparse.Namespace(scales=list(SCALES), frame_ids=list(run.frame_ids), height=height, width=width,
                             batch_size=run.batch_size, min_depth=run.model.min_depth, max_depth=run.model.max_depth,
                             pose_model_type="separate_resnet", pose_model_input="pairs", v1_multiscale=False,
                             disable_automasking=not run.loss.automask, avg_reprojection=False, predictive_mask=False,
                             no_ssim=False, disparity_smoothness=run.loss.smoothness, use_stereo=False)
    t = trainer_module.Trainer.__new__(trainer_module.Trainer)
    t.opt, t.device = opt, torch.device("cpu")
    t.num_scales, t.num_input_frames, t.num_pose_frames, t.use_pose_net = len(SCALES), len(run.frame_ids), 2, True
    encoder = networks.ResnetEncoder(18, False)
    pose_encoder = networks.ResnetEncoder(18, False, num_input_images=2)
    t.models = {"encoder": encoder, "depth": networks.DepthDecoder(encoder.num_ch_enc, opt.scales),
                "pose_encoder": pose_encoder,
                "pose": networks.PoseDecoder(pose_encoder.num_ch_enc, num_input_features=1,
                                             num_frames_to_predict_for=2)}
    for name, module in t.models.items():
        _load_into(module, init / f"{name}.pth")
        module.train()
    t.ssim = layers.SSIM()
    t.backproject_depth = {0: layers.BackprojectDepth(run.batch_size, height, width)}
    t.project_3d = {0: layers.Project3D(run.batch_size, height, width)}
    return t


def monodepth2_inputs(batch: dict, frame_ids: tuple[int, ...]) -> dict:
    """One uwdepth batch (inputs/targets [B,F,3,H,W], K, inv_K) as Monodepth2's inputs dict."""
    inputs = {("K", 0): batch["K"], ("inv_K", 0): batch["inv_K"]}
    h, w = batch["targets"].shape[-2:]
    for j, fid in enumerate(frame_ids):
        inputs[("color_aug", fid, 0)] = batch["inputs"][:, j]
        for s in SCALES:
            target = batch["targets"][:, j]
            inputs[("color", fid, s)] = target if s == 0 else nn.functional.interpolate(
                target, (h // 2**s, w // 2**s), mode="area")
    return inputs


def train_monodepth2(trainer_module, run: RunConfig, cache: Cache, init: Path, out: Path) -> dict:
    """Monodepth2's process_batch + backward + Adam for run.steps on uwdepth's batches; the weights are
    saved as a uwdepth model folder (the same files), so that both sides are evaluated alike."""
    t = monodepth2_trainer(trainer_module, run, cache.height, cache.width, init)
    params = [p for m in t.models.values() for p in m.parameters()]
    optimizer = torch.optim.Adam(params, lr=run.lr)
    batcher = Batcher(cache.split("train"), {i: cache.K(i) for i in range(len(cache.scenes))}, run.frame_ids,
                      run.augment)
    cuda = torch.Tensor.cuda
    start = time.perf_counter()
    try:
        torch.Tensor.cuda = lambda self, *a, **k: self  # compute_losses moves its tie-break noise with .cuda()
        for step in range(run.steps):
            _, losses = t.process_batch(monodepth2_inputs(batcher.batch(step, run.batch_size, run.seed), run.frame_ids))
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            optimizer.step()
    finally:
        torch.Tensor.cuda = cuda
    seconds = time.perf_counter() - start
    nets = build_networks(run.model)
    state = {"encoder.pth": t.models["encoder"], "depth.pth": t.models["depth"],
             "pose_encoder.pth": t.models["pose_encoder"], "pose.pth": t.models["pose"]}
    out.mkdir(parents=True, exist_ok=True)
    for name, module in state.items():
        torch.save({k: v for k, v in module.state_dict().items() if k not in ckpt.CLASSIFIER_KEYS}, out / name)
    ckpt.load_weights(out, nets.depth, nets.pose)
    ckpt.save_weights(out, nets.depth, nets.pose, model_info(run.model, cache.height, cache.width))
    return {"seconds": seconds, "frames_per_s": run.steps * run.batch_size / seconds,
            "final_loss": float(losses["loss"].detach())}


# Where the two steps agree: at step 0 they are one computation in float32, so their relative
# differences are of the order of its rounding, the gradient's (a sum over millions of weights, by
# other kernels: uwdepth's SSIM backward and weight-gradient route) larger than the loss's. "Parted"
# is the first step whose loss differs by more than PARTED.
AGREE = {"loss": 1e-5, "grad_norm": 1e-4}
PARTED = 1e-3


def _grad_norm(params: list[torch.Tensor]) -> float:
    return float(torch.sqrt(sum((p.grad.double() ** 2).sum() for p in params if p.grad is not None)))


@contextlib.contextmanager
def _monodepth2_as_meant(trainer_module):
    """Monodepth2's warp with align_corners=True, as its (W - 1) normalisation means it (torch >= 1.3
    defaults to False), and its .cuda() tie-break noise kept on the CPU."""
    sample, cuda = torch.nn.functional.grid_sample, torch.Tensor.cuda
    trainer_module.F.grid_sample = lambda *a, **k: sample(*a, **{**k, "align_corners": True})
    torch.Tensor.cuda = lambda self, *a, **k: self
    try:
        yield
    finally:
        trainer_module.F.grid_sample, torch.Tensor.cuda = sample, cuda


def lockstep(trainer_module, run: RunConfig, cache: Cache, init: Path, *, float64: bool = False) -> list[dict]:
    """Both steps side by side from the same weights on the same batch k at step k, each then taking
    its own Adam step: per step, each side's loss and gradient norm (before its step) and their
    relative differences. uwdepth's side is the training step as train() runs it (channels_last
    networks, training_losses, backward, Adam at a constant rate). float64: both sides in float64,
    where a float32 difference that is rounding falls to float64's and a real one stays."""
    with _default_dtype(torch.float64 if float64 else torch.get_default_dtype()):
        t = monodepth2_trainer(trainer_module, run, cache.height, cache.width, init)
        nets = build_networks(run.model)
        ckpt.load_weights(init, nets.depth, nets.pose)
        if float64:
            for module in (*t.models.values(), nets.depth, nets.pose):
                module.double()
            t.backproject_depth = {0: t.backproject_depth[0].double()}
            t.project_3d = {0: t.project_3d[0].double()}
        for net in (nets.depth, nets.pose):
            net.to(memory_format=torch.channels_last).train()
        theirs = [p for m in t.models.values() for p in m.parameters()]
        ours = list(nets.depth.parameters()) + list(nets.pose.parameters())
        optimizers = torch.optim.Adam(theirs, lr=run.lr), torch.optim.Adam(ours, lr=run.lr)
        batcher = Batcher(cache.split("train"), {i: cache.K(i) for i in range(len(cache.scenes))}, run.frame_ids,
                          run.augment)
        rows = []
        with _monodepth2_as_meant(trainer_module):
            for step in range(run.steps):
                batch = batcher.batch(step, run.batch_size, run.seed)
                if float64:
                    batch = {k: v.double() for k, v in batch.items()}
                loss_m = t.process_batch(monodepth2_inputs(batch, run.frame_ids))[1]["loss"]
                loss_u = training_losses(nets.depth, nets.pose, batch, run.loss, run.model, frame_ids=run.frame_ids,
                                         noise_generator=torch.Generator().manual_seed(step))["loss"]
                for optimizer, loss in zip(optimizers, (loss_m, loss_u)):
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                norms = _grad_norm(theirs), _grad_norm(ours)
                for optimizer in optimizers:
                    optimizer.step()
                rows.append(_step_row(step, (float(loss_m.detach()), float(loss_u.detach())), norms))
    return rows


def _step_row(step: int, losses: tuple[float, float], norms: tuple[float, float]) -> dict:
    return {"step": step, "loss_monodepth2": losses[0], "loss_uwdepth": losses[1],
            "loss_rel_diff": abs(losses[1] - losses[0]) / abs(losses[0]),
            "grad_norm_monodepth2": norms[0], "grad_norm_uwdepth": norms[1],
            "grad_norm_rel_diff": abs(norms[1] - norms[0]) / norms[0]}


@contextlib.contextmanager
def _default_dtype(dtype: torch.dtype):
    """Monodepth2 makes its transforms in the default type."""
    default = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(default)


@contextlib.contextmanager
def _unit_axis():
    """Monodepth2's rotation with a unit axis (Rodrigues' formula exactly, as uwdepth's): its own
    divides the axis-angle vector by (angle + 1e-7), which leaves the axis short by about 1e-7/angle,
    a difference float64 keeps and that weighs most at the start, where the rotations are smallest."""
    layers = sys.modules["layers"]  # Monodepth2's, imported with its trainer
    original = layers.rot_from_axisangle

    def exact(vec: torch.Tensor) -> torch.Tensor:
        rot = torch.zeros((vec.shape[0], 4, 4), dtype=vec.dtype, device=vec.device)
        rot[:, :3, :3] = rotation_from_axis_angle(vec.reshape(-1, 3))
        rot[:, 3, 3] = 1
        return rot

    layers.rot_from_axisangle = exact
    try:
        yield
    finally:
        layers.rot_from_axisangle = original


def lockstep_summary(rows: list[dict]) -> dict:
    """Whether the steps agree at the start (within AGREE) and the first step they part (PARTED)."""
    parted = next((r["step"] for r in rows if r["loss_rel_diff"] > PARTED), None)
    first = rows[0]
    agree = first["loss_rel_diff"] <= AGREE["loss"] and first["grad_norm_rel_diff"] <= AGREE["grad_norm"]
    return {"agree_at_start": agree,
            "first_step_rel_diff": {"loss": first["loss_rel_diff"], "grad_norm": first["grad_norm_rel_diff"]},
            "parted_at": parted, "steps": len(rows), "agree": AGREE, "parted": PARTED}


def score(folder: Path, cache: Cache, raw: Path, splits: Path) -> dict:
    """The evaluate stage's metrics of one model folder on the test split (scene_r included)."""
    _, scenes = layout.load_dataset(raw)
    split = cache.split("test")
    test = evaluate.load_test_frames(scenes, split.ids, [])
    layout_map = evaluate.mean_training_depth(scenes, layout.read_split(splits, "train"), test[0].gt.shape)
    net, info = ckpt.load_depth_model(folder)
    disps = evaluate.predict_disparity(net, np.asarray(split.frames), info["min_depth"], info["max_depth"])
    return evaluate.evaluate_depths(test, None, list(disps), 1e-3, 80.0, layout_map=layout_map)["overall"]


def parity(seeds: list[int], steps: int, batch_size: int, lr: float, work: Path, *, data: Path = Path("data")) -> dict:
    """Both sides for every seed; per-seed metrics and the differences' intervals."""
    cache = Cache(data / "cache")
    per_seed = {}
    with monodepth2_imports() as trainer_module:
        for seed in seeds:
            shutil.rmtree(work / f"s{seed}", ignore_errors=True)  # every run trains anew: no checkpoint to resume
            run = baseline_run(seed, steps, batch_size, lr)
            init = initial_weights(run, cache, work / f"s{seed}" / "init")
            theirs = train_monodepth2(trainer_module, run, cache, init, work / f"s{seed}" / "monodepth2")
            start = time.perf_counter()
            ours = train(run, cache, work / f"s{seed}" / "uwdepth", work / f"s{seed}" / "checkpoint", init,
                         progress=False)
            ours_seconds = time.perf_counter() - start
            scored = {side: score(work / f"s{seed}" / side, cache, data / "raw", data / "splits")
                      for side in ("monodepth2", "uwdepth")}
            per_seed[f"s{seed}"] = {
                "monodepth2": {**theirs, **scored["monodepth2"]},
                "uwdepth": {"seconds": ours_seconds, "frames_per_s": ours["frames_per_s"], **scored["uwdepth"]}}
    differences = {}
    for metric in ("abs_rel", "rmse", "a1", "scene_r"):
        d = np.array([r["uwdepth"][metric] - r["monodepth2"][metric] for r in per_seed.values()])
        low, high = run_level_interval(d)
        differences[metric] = {"mean": float(d.mean()), "ci_low": low if np.isfinite(low) else None,
                               "ci_high": high if np.isfinite(high) else None, "per_seed": d.tolist()}
    return {"steps": steps, "batch_size": batch_size, "lr": lr, "size": [cache.width, cache.height],
            "model": dataclasses.asdict(FULL_WIDTH), "threads": torch.get_num_threads(), "seeds": per_seed,
            "difference_uwdepth_minus_monodepth2": differences}


def markdown(result: dict, cpu: str) -> str:
    """reports/parity.md: per seed both sides' metrics and time, then the differences."""
    lines = ["# Quality parity with Monodepth2's own training step", "",
             "The baseline recipe (alpha 0.15, no automasking) at full width, "
             f"{result['size'][0]}x{result['size'][1]}, batch {result['batch_size']}, {result['steps']} steps at a "
             f"constant {result['lr']:g}, from the same random weights and on the same batches per seed; "
             f"{result['threads']} threads; {cpu}. Generated by `make parity`. "
             "Monodepth2 runs as it is, with its half-pixel grid_sample offset under torch >= 1.3 (see "
             "uwdepth.tools.parity).", "",
             "| seed | side | AbsRel | RMSE | d<1.25 | scene_r | frames/s | minutes |",
             "|---|---|---|---|---|---|---|---|"]
    for seed, sides in result["seeds"].items():
        for side, r in sides.items():
            lines.append(f"| {seed} | {side} | {r['abs_rel']:.4f} | {r['rmse']:.3f} | {r['a1']:.3f} | "
                         f"{r['scene_r']:.3f} | {r['frames_per_s']:.1f} | {r['seconds'] / 60:.1f} |")
    lines += ["", "uwdepth minus Monodepth2, mean over seeds with a 95 % t interval over seeds:", "",
              "| metric | difference | 95 % interval |", "|---|---|---|"]
    for metric, d in result["difference_uwdepth_minus_monodepth2"].items():
        interval = "(one seed: none)" if d["ci_low"] is None else f"[{d['ci_low']:+.4f}, {d['ci_high']:+.4f}]"
        lines.append(f"| {metric} | {d['mean']:+.4f} | {interval} |")
    return "\n".join(lines) + "\n"


def lockstep_markdown(result: dict, cpu: str) -> str:
    """reports/parity_lockstep.md: both steps side by side, step by step, and where they part."""
    s, rows = result["summary"], result["rows"]
    start = s["first_step_rel_diff"]
    tolerance = f"tolerances {s['agree']['loss']:g} and {s['agree']['grad_norm']:g}"
    verdict = (f"They agree at step 0 (relative difference of the loss {start['loss']:.1e}, of the gradient norm "
               f"{start['grad_norm']:.1e}; {tolerance})" if s["agree_at_start"] else
               f"They do NOT agree at step 0 (relative difference of the loss {start['loss']:.1e}, of the gradient "
               f"norm {start['grad_norm']:.1e}; {tolerance})")
    f64 = s.get("first_step_float64")
    rounding = "" if f64 is None else (
        f" In float64, step 0's relative differences are {f64['loss_rel_diff']:.1e} (loss) and "
        f"{f64['grad_norm_rel_diff']:.1e} (gradient norm): "
        + ("the float32 difference is rounding." if f64["grad_norm_rel_diff"] < 1e-9 else
           "a difference that float64 does not remove, so not rounding alone."))
    unit = s.get("first_step_float64_unit_axis")
    if unit is not None:
        rounding += (" With Monodepth2's rotation given a unit axis (its axis-angle vector is divided by "
                     "angle + 1e-7, so its axis falls short of unit length by about 1e-7/angle), they are "
                     f"{unit['loss_rel_diff']:.1e} and {unit['grad_norm_rel_diff']:.1e}: "
                     + ("that epsilon is the whole difference; the rest of the float32 gap is rounding."
                        if unit["grad_norm_rel_diff"] < 1e-9 else "the epsilon is not the whole difference."))
    parted = (f"the losses part (relative difference above {s['parted']:g}) at step {s['parted_at']}" if
              s["parted_at"] is not None else f"the losses stay within {s['parted']:g} for all {s['steps']} steps")
    lines = ["# Quality parity, step by step: Monodepth2's Trainer.process_batch against uwdepth's step", "",
             f"The baseline recipe at full width, {result['size'][0]}x{result['size'][1]}, batch "
             f"{result['batch_size']}, Adam at a constant {result['lr']:g}, seed {result['seed']}: both from the same "
             "random weights, on batch k at step k, each taking its own optimizer step. Monodepth2's warp samples "
             "with align_corners=True, as its (W - 1) normalisation means it. "
             f"{result['threads']} threads; {cpu}. Generated by `make parity`.", "",
             f"{verdict}; {parted}.{rounding} From step 1 on each side trains its own weights, so a difference "
             "at step 0 grows as training amplifies it: the curves part gradually rather than at a step that "
             "changes the computation.", "",
             *_step_table(rows, s)]
    if result.get("unit_axis") is not None:
        lines += _unit_axis_markdown(result["unit_axis"])
    return "\n".join(lines) + "\n"


def _unit_axis_markdown(unit: dict) -> list[str]:
    """The section of the steps with Monodepth2's rotation given a unit axis: float64 first, then float32."""
    u, f64 = unit["summary"], unit.get("float64_rows") or []
    worst = {k: max(r[f"{k}_rel_diff"] for r in f64) for k in ("loss", "grad_norm")} if f64 else None
    exact = worst is not None and max(worst.values()) < 1e-9
    in_float64 = "" if worst is None else (
        f"In float64 they agree step by step: over the first {len(f64)} steps the largest relative differences are "
        f"{worst['loss']:.1e} (loss) and {worst['grad_norm']:.1e} (gradient norm). " if exact else
        f"In float64, over the first {len(f64)} steps the largest relative differences are {worst['loss']:.1e} "
        f"(loss) and {worst['grad_norm']:.1e} (gradient norm): more than rounding. ")
    start = u["first_step_rel_diff"]
    agree = "they agree at step 0" if u["agree_at_start"] else "they do NOT agree at step 0"
    parted = (f"the losses part (above {u['parted']:g}) at step {u['parted_at']}" if u["parted_at"] is not None
              else f"the losses stay within {u['parted']:g} for all {u['steps']} steps")
    return ["", "## With Monodepth2's rotation given a unit axis", "",
            f"The same steps with that one difference removed. {in_float64}In float32 {agree} (relative differences "
            f"{start['loss']:.1e} and {start['grad_norm']:.1e}), and {parted}"
            + (": what parts them there is float32 rounding, amplified by training." if exact else "."), "",
            *_step_table(unit["rows"], u)]


def _step_table(rows: list[dict], summary: dict) -> list[str]:
    """About twenty rows of the step-by-step table, with the last step and the step where they part."""
    lines = ["| step | loss, Monodepth2 | loss, uwdepth | relative difference | gradient norm, Monodepth2 | "
             "gradient norm, uwdepth | relative difference |", "|---|---|---|---|---|---|---|"]
    shown = {r["step"] for r in rows if r["step"] % max(1, len(rows) // 20) == 0} | {rows[-1]["step"]}
    if summary["parted_at"] is not None:
        shown.add(summary["parted_at"])
    for r in rows:
        if r["step"] in shown:
            lines.append(f"| {r['step']} | {r['loss_monodepth2']:.6f} | {r['loss_uwdepth']:.6f} | "
                         f"{r['loss_rel_diff']:.1e} | {r['grad_norm_monodepth2']:.5f} | {r['grad_norm_uwdepth']:.5f} | "
                         f"{r['grad_norm_rel_diff']:.1e} |")
    return lines


def run_lockstep(seed: int, steps: int, batch_size: int, lr: float, work: Path, *, data: Path = Path("data")) -> dict:
    cache = Cache(data / "cache")
    run = baseline_run(seed, steps, batch_size, lr)
    init = initial_weights(run, cache, work / f"lockstep_s{seed}" / "init")
    with monodepth2_imports() as trainer_module:
        rows = lockstep(trainer_module, run, cache, init)
        in_float64 = lockstep(trainer_module, dataclasses.replace(run, steps=1), cache, init, float64=True)
        with _unit_axis():
            unit_float64 = lockstep(trainer_module, dataclasses.replace(run, steps=min(FLOAT64_STEPS, steps)), cache,
                                    init, float64=True)
            unit_rows = lockstep(trainer_module, run, cache, init)
    return {"seed": seed, "steps": steps, "batch_size": batch_size, "lr": lr, "size": [cache.width, cache.height],
            "threads": torch.get_num_threads(),
            "summary": {**lockstep_summary(rows), "first_step_float64": in_float64[0],
                        "first_step_float64_unit_axis": unit_float64[0]},
            "rows": rows, "unit_axis": {"summary": lockstep_summary(unit_rows), "rows": unit_rows,
                                        "float64_rows": unit_float64}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=2e-4)
    parser.add_argument("--work", type=Path, default=Path("data/parity"))
    parser.add_argument("--out", type=Path, default=Path("reports"))
    parser.add_argument("--lockstep", type=int, default=0, metavar="STEPS",
                        help="first compare the two steps side by side for STEPS steps (the first seed)")
    parser.add_argument("--only-lockstep", action="store_true", help="then stop (no trained comparison)")
    args = parser.parse_args(argv)
    if not (Path("data") / "cache").is_dir():
        raise UwdepthError("data/cache: missing; run `dvc repro preprocess` first")
    machine = describe_machine()
    cpu = f"{machine['cpu']}, {machine['cores']} cores, torch {machine['torch']}"
    try:
        if args.lockstep:
            steps = run_lockstep(args.seeds[0], args.lockstep, args.batch_size, args.lr, args.work)
            atomic_write_text(args.out / "parity_lockstep.json", to_json({**steps, "machine": machine}))
            atomic_write_text(args.out / "parity_lockstep.md", lockstep_markdown(steps, cpu))
            s = steps["summary"]
            print(f"parity: step by step, agree at step 0: {s['agree_at_start']}; parted at step {s['parted_at']} "
                  f"-> {args.out}/parity_lockstep.md")
            if args.only_lockstep:
                return 0
        result = parity(args.seeds, args.steps, args.batch_size, args.lr, args.work)
    except ImportError as err:
        raise UwdepthError(f"the monodepth2 package is not installed ({err}); `pip install -e '.[test]'`") from None
    atomic_write_text(args.out / "parity.json", to_json({**result, "machine": machine}))
    atomic_write_text(args.out / "parity.md", markdown(result, cpu))
    d = result["difference_uwdepth_minus_monodepth2"]["abs_rel"]
    print(f"parity: AbsRel uwdepth - Monodepth2 {d['mean']:+.4f} over {len(args.seeds)} seed(s) "
          f"-> {args.out}/parity.md")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
