"""The learning-curve pilot's rule: how many steps a row trains, read from the baseline's val curve
alone, before any verdict is seen.

The pilot trains the baseline from starts 0 and 1 at a constant learning rate and scores the val
split every few steps. The rule:

- the curve is the mean over the pilot's seeds of val AbsRel at each checkpoint, smoothed by a
  centred running mean over three checkpoints (one checkpoint's val score is noisy);
- the seed spread is the sample std over seeds of val AbsRel, averaged over the checkpoints of
  the pilot's second half;
- the plateau is the first checkpoint N (at least a quarter of the pilot in) at which the last
  quarter, 3N/4 -> N, improves the curve by less than the seed spread, and all that the rest of the
  pilot still gains, curve(N) - min over later checkpoints, is less than the seed spread too (a
  flat stretch of a curve that falls again later is not a plateau);
- the rows train min(plateau, the budget's max_steps) steps, at the pilot's constant rate.

Where the curve never flattens within the pilot, the plateau is not reached and the budget decides.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uwdepth.config import Params

VAL_CURVE = Path("plots") / "metrics" / "val" / "abs_rel.tsv"  # inside a run's DVCLive folder


@dataclass(frozen=True)
class StepChoice:
    """What the rule found. plateau: the first step where the curve flattens, or None."""

    plateau: int | None
    steps: int
    seed_spread: float
    budget: int

    @property
    def reason(self) -> str:
        if self.plateau is None:
            return (f"the val curve had not flattened by the pilot's end, so the budget decides: {self.steps} steps, "
                    "the most that fit")
        if self.plateau > self.budget:
            return (f"the val curve flattens at {self.plateau} steps, beyond the budget's {self.budget}: "
                    f"{self.steps} steps, the most that fit")
        return (f"the val curve flattens at {self.plateau} steps (its last quarter improves val AbsRel by less "
                f"than the seed spread, {self.seed_spread:.4f}), within the budget's {self.budget}")


def read_val_curves(curves_root: Path, seeds: list[int]) -> pd.DataFrame:
    """Every pilot seed's val AbsRel by step: a frame indexed by step, one column per seed ("s0"),
    only the steps every seed logged. curves_root: the pilot's curves folder (s<seed>/plots/...)."""
    columns = {}
    for seed in seeds:
        tsv = Path(curves_root) / f"s{seed}" / VAL_CURVE
        table = pd.read_csv(tsv, sep="\t")
        columns[f"s{seed}"] = table.set_index("step")["abs_rel"]
    return pd.DataFrame(columns).dropna().sort_index()


def smoothed(curve: pd.Series) -> pd.Series:
    """Centred running mean over three checkpoints (two at the ends)."""
    return curve.rolling(3, center=True, min_periods=1).mean()


def choose_steps(curves: pd.DataFrame, budget: int) -> StepChoice:
    """The rule of the module docstring. curves: read_val_curves' frame (>= 2 seeds for a spread)."""
    steps = curves.index.to_numpy()
    mean = smoothed(curves.mean(axis=1))
    late = curves.loc[steps >= steps[-1] / 2]
    spread = float(late.std(axis=1, ddof=1).mean()) if curves.shape[1] > 1 else float("nan")
    plateau = None
    for n in steps[steps >= steps[-1] / 4]:
        earlier = steps[steps <= 0.75 * n]
        last_quarter = mean[earlier[-1]] - mean[n] if len(earlier) else np.inf
        still_to_gain = mean[n] - mean[steps >= n].min()
        if last_quarter < spread and still_to_gain < spread:
            plateau = int(n)
            break
    chosen = budget if plateau is None else min(plateau, budget)
    return StepChoice(plateau=plateau, steps=int(chosen), seed_spread=spread, budget=int(budget))


def pilot_setting(params: Params) -> dict:
    """What a pilot's choice holds for: everything that shapes its curve. The data, its training size,
    the networks, the optimiser, the frame offsets, the starts (pretrain) and the piloted row's own
    loss and augmentation (None where this run has no such row)."""
    row = params.pilot.row
    loss, augment = params.ablation(row) if row in params.ablations else (None, None)
    return json.loads(json.dumps({
        "data": params.data.source, "size": [params.preprocess.width, params.preprocess.height],
        "model": dataclasses.asdict(params.model), "lr": params.train.lr, "batch_size": params.train.batch_size,
        "frame_ids": params.train.frame_ids, "row": row,
        # the starts' recipe; which seeds have one, and how often they checkpoint, shape no curve
        "pretrain": {k: v for k, v in dataclasses.asdict(params.pretrain).items() if k not in ("seeds", "checkpoint_every")},
        "loss": loss and dataclasses.asdict(loss), "augment": augment and dataclasses.asdict(augment)}))


def _shaping(setting: dict) -> dict:
    """A setting without what shapes no curve: the cached filtered copies, which only the authors'
    homomorphic variant (apply_to: input_and_target) reads."""
    augment = setting.get("augment") or {}
    hom = augment.get("homomorphic") or {}
    if hom.get("apply_to", "input") == "input":
        hom = {k: v for k, v in hom.items() if k != "variants"}
        setting = {**setting, "augment": {**augment, "homomorphic": hom}}
    return setting


def holds_for(choice: dict | None, params: Params) -> bool:
    """Whether a pilot's choice (reports/pilot/choice.json) was made for this run's setting."""
    return choice is not None and _shaping(choice.get("setting") or {}) == _shaping(pilot_setting(params))


def steps_note(choice: dict | None, params: Params) -> tuple[str, bool]:
    """In words, how this run's train.steps relate to the pilot's choice (reports/pilot/choice.json,
    None when there is none), and whether the run follows it (False: a smoke run or an unpiloted setting,
    whose verdicts are not evidence of the method)."""
    steps = params.train.steps
    if choice is None:
        return (f"No learning-curve pilot was run for this setting (`make pilot`): the rows' {steps} steps were "
                "not fixed by one.", False)
    if not holds_for(choice, params):
        return (f"The learning-curve pilot in reports/pilot/ was run on another setting (data, size, networks or "
                f"optimiser): the rows' {steps} steps were not fixed by a pilot of this one.", False)
    if params.train.lr_step < steps:
        return (f"The rows drop their learning rate at step {params.train.lr_step} of {steps}; the pilot ran at a constant "
                "rate, so its choice does not hold for this schedule.", False)
    if steps != choice["steps"]:
        return (f"**A smoke run**: the rows trained {steps} steps, not the {choice['steps']} the pilot chose; its "
                "numbers show the pipeline runs, not what the method does.", False)
    return f"The rows trained {steps} steps, as the pilot chose: {choice['reason']}.", True


def read_choice(path: Path) -> dict | None:
    """reports/pilot/choice.json, or None where no pilot was run."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None
