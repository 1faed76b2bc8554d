"""The learning-curve pilot (`make pilot`, outside `dvc repro`): pilot.row alone at pilot.seeds,
pilot.steps at a constant learning rate, validated every pilot.val_every steps, from the fixed
start (train.init_from) or, without one, from each seed's own start (`dvc repro pretrain` first).
It writes the val curves, the steps its rule chooses (uwdepth.evaluation.learning_curve) and the
seeds the power rule asks for (uwdepth.evaluation.power) to reports/pilot/; the rows' train.steps
and train.seeds are set from it by hand, before any verdict is read, and the report draws the
curve (learning_curve.png)."""

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from uwdepth.atomic import atomic_write_text, to_json
from uwdepth.config import load_params, resolution_scale
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import ConfigError, run_cli
from uwdepth.evaluation.evaluate import average_scene_val_abs_rel
from uwdepth.evaluation.learning_curve import choose_steps, pilot_setting, read_val_curves, seed_count
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.machine import describe_machine
from uwdepth.method.runs import plan_stage, row_starts, train_ablation
from uwdepth.method.train import RunConfig

START, REPORTS = Path("data/models/pretrain"), Path("reports/pilot")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--choose-only", action="store_true",
                        help="apply the rule to the curves already in reports/pilot (after changing pilot.max_steps)")
    args = parser.parse_args(argv)
    params = load_params()
    cfg = params.pilot
    if len(cfg.seeds) < 2:
        raise ConfigError(f"params.yaml: pilot.seeds needs two seeds or more for the seed spread, got {cfg.seeds}")
    if args.choose_only:
        return write_choice(params)
    loss, augment = params.ablation(cfg.row)
    starts = row_starts(params.train.init_from, START, cfg.seeds)
    missing = [s for s, start in starts.items() if start is None]
    if missing:
        raise ConfigError(f"pilot.seeds {missing}: no start in {START} (run `dvc repro pretrain` with them in "
                          "pretrain.seeds, or name the fixed start in train.init_from)")
    cache = Cache("data/cache")
    if not cache.has("val"):
        raise ConfigError("data.val_frames: the pilot reads the val split's AbsRel, and this data has none")
    scale = resolution_scale(params.preprocess.reference_width, cache.width)
    compute = claim_compute(params.train.device, params.train.precision, params.hardware.gpu_locks)
    train = compute.applied_to(params.train)
    runs = [dataclasses.replace(RunConfig.from_config(train, params.model, loss, augment, seed, steps=cfg.steps,
                                                      scale=scale, lr_step=cfg.steps),  # constant: no drop in the run
                                checkpoint_every=cfg.val_every, validate=True, keep="last")
            for seed in cfg.seeds]
    workers, threads, gpus = plan_stage(len(runs), train.device, params.hardware)
    summary = train_ablation("pilot", runs, cache, Path("data/pilot"), Path("data/checkpoints/pilot"),
                             live_dir=REPORTS / "curves", summary_path=REPORTS / "train.json", starts=starts,
                             extra={"row": cfg.row, "constant_lr": train.lr, "compute": compute.describe()},
                             workers=workers, threads=threads, val_metrics=depth_metrics, gpus=gpus)
    fps = [r["frames_per_s"] for r in summary["runs"].values()]
    print(f"pilot: {cfg.row}, {len(runs)} seed(s), {cfg.steps} steps at {fps} frames/s")
    return write_choice(params)


def write_choice(params) -> int:
    """Apply the rule to the pilot's curves: reports/pilot/choice.json, with the setting it holds for
    (so that a report of other data or networks does not read it as theirs)."""
    cfg = params.pilot
    choice = choose_steps(read_val_curves(REPORTS / "curves", cfg.seeds), cfg.max_steps)
    trained = json.loads((REPORTS / "train.json").read_text())
    threads = trained["threads_per_worker"]  # each seed's, not this process's
    seconds_per_step = max(r["seconds"] for r in trained["runs"].values()) / cfg.steps  # the seeds side by side
    average = average_scene_val_abs_rel(Path("data/raw"), Path("data/splits"), Cache("data/cache").split("val").depth)
    seeds = seed_count(read_val_curves(REPORTS / "curves", cfg.seeds), choice, average,
                       rows=len(params.ablations), seconds_per_seed_step=seconds_per_step / len(cfg.seeds),
                       train_minutes=cfg.train_minutes)
    reason = f"{choice.reason}; {seeds['reason']}"
    record = {**dataclasses.asdict(choice), "reason": reason, "steps": seeds["steps"], "step_rule_steps": choice.steps,
              "power": seeds, "row": cfg.row, "seeds": cfg.seeds, "pilot_steps": cfg.steps, "val_every": cfg.val_every,
              "setting": pilot_setting(params), "machine": {**describe_machine(), "threads": threads}}
    atomic_write_text(REPORTS / "choice.json", to_json(record))
    print(f"pilot: {choice.reason}")
    print(f"pilot: {seeds['seeds']} seeds, {seeds['steps']} steps ({seeds['reason']})")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
