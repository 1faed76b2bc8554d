"""The learning-curve pilot's rule: how many steps a row trains, read from the baseline's val curve
alone, before any verdict is seen.

The pilot trains the baseline at a few seeds from the fixed start (or, without one, each seed from
its own start) at a constant learning rate and scores the val split every few steps. The rule:

- the curve is the mean over the pilot's seeds of val AbsRel at each checkpoint, smoothed by a
  centred running mean over three checkpoints (one checkpoint's val score is noisy);
- the seed spread is the sample std over seeds of val AbsRel, averaged over the checkpoints of
  the pilot's second half (from one fixed start: the noise of one run, not of its start);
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
from uwdepth.evaluation.claims import CLAIMS
from uwdepth.evaluation.power import seeds_for_power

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


FEWEST_SEEDS = 3  # below three, a t interval over seeds has 1 degree of freedom and decides nothing


def seed_count(curves: pd.DataFrame, choice: StepChoice, layout_abs_rel: float, *, rows: int,
               seconds_per_seed_step: float, train_minutes: float) -> dict:
    """The power rule (uwdepth.evaluation.power) at the chosen steps, with the rule's seed spread (one
    run's noise from the fixed start): claim (0) at the pilot's val difference to the average-scene
    map (layout_abs_rel), and each paired AbsRel claim at the paper's effect (its relative change
    applied to the pilot's val AbsRel) with the spread of a difference of two independent runs
    (sqrt 2 times one's; pairing by seed can only shrink it); capped by the seeds that train_minutes
    holds for `rows` rows at seconds_per_seed_step. Where that cap is below FEWEST_SEEDS, the steps
    drop to the last checkpoint at which the budget holds FEWEST_SEEDS. curves: read_val_curves' frame.
    Returns the steps and seeds the rows train, with every figure the rule read."""
    spread, budget_s = choice.seed_spread, train_minutes * 60

    def most_seeds(steps: int) -> int:
        return int(budget_s / (rows * steps * seconds_per_seed_step))

    steps = choice.steps
    if most_seeds(steps) < FEWEST_SEEDS:
        fitting = [int(n) for n in curves.index if n <= steps and most_seeds(int(n)) >= FEWEST_SEEDS]
        steps = max(fitting) if fitting else steps
    most = max(1, most_seeds(steps))
    at = float(smoothed(curves.mean(axis=1)).loc[curves.index <= steps].iloc[-1])
    difference = at - layout_abs_rel
    claim0 = seeds_for_power(difference, spread, most, fewest=FEWEST_SEEDS)
    paired = {f"({c.key}) {c.text}": seeds_for_power(c.paper_effect * at, spread * np.sqrt(2), most,
                                                      fewest=FEWEST_SEEDS)
              for c in CLAIMS if c.metric == "abs_rel"}
    seeds = min(max([claim0["seeds"], *(p["seeds"] for p in paired.values())]), most)
    why = "the step rule" if steps == choice.steps else f"down from {choice.steps}, so that {FEWEST_SEEDS} seeds fit"
    reason = (f"{steps} steps ({why}); "
              f"claim (0) needs {claim0['needed']} seeds at val difference {difference:+.4f} and spread {spread:.4f}; "
              f"{rows} rows at {seconds_per_seed_step:.4f} s per seed and step hold {most} in {train_minutes:g} min")
    return {"steps": steps, "seeds": seeds, "most_in_budget": most, "claim_0": claim0, "paired": paired,
            "val_abs_rel": at, "val_difference": difference, "val_spread": spread,
            "val_layout_abs_rel": layout_abs_rel, "seconds_per_seed_step": seconds_per_seed_step, "rows": rows,
            "train_minutes": train_minutes, "reason": reason}


def pilot_setting(params: Params) -> dict:
    """What a pilot's choice holds for: everything that shapes its curve. The data, its training size,
    the networks, the optimiser, the frame offsets, the starts (pretrain) and the piloted row's own
    loss and augmentation (None where this run has no such row)."""
    row = params.pilot.row
    loss, augment = params.ablation(row) if row in params.ablations else (None, None)
    return json.loads(json.dumps({
        "data": params.data.source, "size": [params.preprocess.width, params.preprocess.height],
        "model": dataclasses.asdict(params.model), "lr": params.train.lr, "batch_size": params.train.batch_size,
        "frame_ids": params.train.frame_ids, "row": row, "start": params.train.init_from,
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
