"""The protocol's choices, each re-made on the val split by one rule written before any ran.

Five choices were once read off the test split (docs/history.md). Each is now a question with a
few options; every option trains from the same weights at the same seeds and is scored by its
val AbsRel at its last step (the in-air options zero-shot on the underwater val frames). The rule:

- one question at a time, each from the earlier defaults (the others kept as they were);
- the option with the lowest mean val AbsRel over the seeds wins, whatever it is; an exact tie
  keeps the earlier default.

The in-air questions (steps, frame offsets) come first, since they make the start; the
fine-tune questions (automasking, rate, smoothness) then train the baseline row from that start.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uwdepth.config import HardwareConfig, Params, TrainConfig, merge_override
from uwdepth.data.cache import Cache
from uwdepth.evaluation.learning_curve import read_val_curves
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.method.runs import plan_stage, train_ablation
from uwdepth.method.train import RunConfig


@dataclass(frozen=True)
class Question:
    """One protocol choice. options: label -> the settings it changes (dotted param keys);
    default: the label of the earlier default; phase: "in_air" (trains a start) or "fine_tune"
    (trains the baseline row from the fixed start)."""

    name: str
    phase: str
    default: str
    options: dict[str, dict] = field(default_factory=dict)


QUESTIONS = (
    Question("in_air_steps", "in_air", "800", {
        "400": {"pretrain.steps": 400, "pretrain.lr_step": 300},
        "800": {"pretrain.steps": 800, "pretrain.lr_step": 600},
        "1600": {"pretrain.steps": 1600, "pretrain.lr_step": 1200}}),
    Question("in_air_frames", "in_air", "t+-1", {
        "t+-1": {"pretrain.frame_ids": [0, -1, 1]},
        "t+-2": {"pretrain.frame_ids": [0, -2, 2]}}),
    Question("automask", "fine_tune", "off", {
        "off": {"loss.automask": False},
        "on": {"loss.automask": True}}),
    Question("fine_tune_lr", "fine_tune", "2e-4", {
        "2e-4": {"train.lr": 2e-4},
        "1e-4": {"train.lr": 1e-4}}),
    Question("smoothness", "fine_tune", "1e-3", {
        "1e-3": {"loss.smoothness": 1e-3},
        "1e-4": {"loss.smoothness": 1e-4}}),
)


def earlier_defaults() -> dict:
    """Every question's earlier default, as settings: the base each option changes one question of,
    whatever params.yaml holds now (which carries the choices once made)."""
    return {key: value for q in QUESTIONS for key, value in q.options[q.default].items()}


def question(name: str) -> Question:
    return next(q for q in QUESTIONS if q.name == name)


def pick(question: Question, scores: dict[str, list[float]]) -> dict:
    """The rule of the module docstring. scores: option label -> val AbsRel per seed (the same seeds
    for every option). Returns the choice with every option's mean and std over seeds."""
    means = {label: float(np.mean(v)) for label, v in scores.items()}
    best = min(means.values())
    winner = question.default if means[question.default] == best else min(means, key=means.get)
    return {"question": question.name, "phase": question.phase, "default": question.default, "chosen": winner,
            "settings": question.options[winner],
            "options": {label: {"mean": means[label], "std": float(np.std(v, ddof=1)) if len(v) > 1 else float("nan"),
                                "per_seed": [float(x) for x in v]} for label, v in scores.items()}}


def with_settings(section, settings: dict, group: str):
    """section (a config dataclass) with the settings under group ("loss.automask" -> automask)."""
    own = {key.split(".", 1)[1]: value for key, value in settings.items() if key.startswith(group + ".")}
    return merge_override(section, own, group) if own else section


def option_runs(params: Params, settings: dict, phase: str, seeds: list[int], fine_tune_steps: int, *, scale: float,
                train: TrainConfig) -> list[RunConfig]:
    """The runs of one option, one per seed: in air with Monodepth2's recipe as the pretrain stage
    trains a start, or the baseline row from the fixed start at a constant rate. settings: the
    option's, on top of every other question's earlier default."""
    settings = {**earlier_defaults(), **settings}
    train = with_settings(train, settings, "train")
    if phase == "in_air":
        pretrain = with_settings(params.pretrain, settings, "pretrain")
        loss, augment = params.start_recipe()
        steps, lr_step, twin, frames = pretrain.steps, pretrain.lr_step, True, tuple(pretrain.frame_ids)
    else:
        loss, augment = params.ablation("baseline")
        loss = with_settings(loss, settings, "loss")
        steps, lr_step, twin, frames = fine_tune_steps, fine_tune_steps, False, tuple(train.frame_ids)
    every = max(1, steps // 4)
    return [dataclasses.replace(RunConfig.from_config(train, params.model, loss, augment, seed, steps=steps,
                                                      use_twin=twin, scale=scale, lr_step=lr_step),
                                checkpoint_every=every, validate=True, keep="last", frame_ids=frames) for seed in seeds]


def run_option(name: str, runs: list[RunConfig], cache: Cache, start: Path | None, device: str,
               *, hardware: HardwareConfig, reports: Path, work: Path = Path("data/choices")) -> list[float]:
    """Train (or, where an identical option already finished, reuse) one option from start (None: random
    or ImageNet weights), its curves and summary under reports, its weights under work; its last val
    AbsRel per seed."""
    key = hashlib.sha256(json.dumps([dataclasses.asdict(r) for r in runs], sort_keys=True, default=str).encode())
    folder = key.hexdigest()[:12]  # options with the same runs (each question's default) train once
    curves = reports / "curves" / folder
    seeds = [r.seed for r in runs]
    if not (reports / "runs" / f"{folder}.json").exists():
        workers, threads, gpus = plan_stage(len(runs), device, hardware)
        train_ablation(name, runs, cache, work / folder, work.parent / "checkpoints" / work.name / folder,
                       live_dir=curves,
                       summary_path=reports / "runs" / f"{folder}.json", starts=dict.fromkeys(seeds, start),
                       extra={"option": name}, workers=workers, threads=threads, val_metrics=depth_metrics, gpus=gpus)
    table = read_val_curves(curves, seeds)
    return [float(table[f"s{s}"].iloc[-1]) for s in seeds]


def choices_markdown(results: list[dict], seeds: list[int], steps: dict[str, int], machine: str) -> str:
    """reports/choices.md: every question, its options' val AbsRel and what the rule chose."""
    lines = ["# The protocol's choices, made on the val split", "",
             f"Generated by `make choices` on {machine}. Seeds {seeds}; the rule is "
             "[src/uwdepth/evaluation/choices.py](../src/uwdepth/evaluation/choices.py)'s docstring, written "
             "before any option ran. Val AbsRel at each option's last step (mean +- std over seeds). "
             f"Fine-tune options train the baseline row {steps.get('fine_tune', '?')} steps from the fixed start.", "",
             "| question | option | val AbsRel | per seed | chosen |", "|---|---|---|---|---|"]
    for result in results:
        for label, score in result["options"].items():
            mark = ("**chosen**" if label == result["chosen"]
                    else "earlier default" if label == result["default"] else "")
            per_seed = ", ".join(f"{x:.4f}" for x in score["per_seed"])
            lines.append(f"| {result['question']} | {label} | {score['mean']:.4f} +- {score['std']:.4f} | {per_seed} "
                         f"| {mark} |")
    return "\n".join(lines) + "\n"
