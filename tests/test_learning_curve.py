"""The learning-curve pilot's rule: the steps come from the baseline's val curve, not from a verdict."""

import numpy as np
import pandas as pd
import pytest

from uwdepth.config import parse_params
from uwdepth.evaluation.learning_curve import choose_steps, pilot_setting, read_val_curves, steps_note


def curves(values: np.ndarray, every: int = 100) -> pd.DataFrame:
    """values [steps, seeds] -> read_val_curves' frame."""
    return pd.DataFrame(values, index=every * np.arange(1, len(values) + 1),
                        columns=[f"s{k}" for k in range(values.shape[1])])


def decaying(n: int, tau: float, offsets=(0.0, 0.004), floor: float = 0.1) -> np.ndarray:
    steps = 100 * np.arange(1, n + 1)
    return np.stack([floor + 0.1 * np.exp(-steps / tau) + o for o in offsets], axis=1)


def test_a_curve_that_flattens_early_chooses_its_plateau():
    choice = choose_steps(curves(decaying(32, tau=300)), budget=3000)
    assert choice.plateau is not None and 800 <= choice.plateau <= 1600 and choice.steps == choice.plateau
    assert choice.seed_spread == pytest.approx(0.004 / np.sqrt(2))
    assert "flattens" in choice.reason


def test_a_curve_still_falling_takes_the_budget():
    falling = np.stack([np.linspace(0.2, 0.1, 32), np.linspace(0.2, 0.1, 32) + 0.001], axis=1)
    choice = choose_steps(curves(falling), budget=1600)
    assert choice.plateau is None and choice.steps == 1600 and "budget decides" in choice.reason


def test_a_plateau_beyond_the_budget_takes_the_budget():
    choice = choose_steps(curves(decaying(32, tau=600)), budget=800)
    assert choice.plateau > 800 and choice.steps == 800 and "beyond the budget" in choice.reason


def test_one_flat_stretch_of_a_noisy_curve_is_not_a_plateau():
    values = np.linspace(0.2, 0.1, 32)
    values[8:12] = values[8]  # flat for four checkpoints, then falling again
    choice = choose_steps(curves(np.stack([values, values + 0.001], axis=1)), budget=10_000)
    assert choice.plateau is None or choice.plateau > 1200


def test_the_curves_are_read_from_each_seeds_dvclive_folder(tmp_path):
    for seed, shift in ((0, 0.0), (1, 0.01)):
        folder = tmp_path / f"s{seed}" / "plots" / "metrics" / "val"
        folder.mkdir(parents=True)
        folder.joinpath("abs_rel.tsv").write_text("timestamp\tstep\tabs_rel\n" + "".join(
            f"0\t{s}\t{0.2 - s / 1e4 + shift}\n" for s in (100, 200, 300)))
    table = read_val_curves(tmp_path, [0, 1])
    assert list(table.columns) == ["s0", "s1"] and list(table.index) == [100, 200, 300]
    assert table.loc[200, "s1"] == pytest.approx(0.19)


def test_a_run_says_whether_it_follows_the_pilot():
    params = parse_params({"ablations": {"baseline": {}}})
    choice = {"steps": params.train.steps, "reason": "r", "setting": pilot_setting(params)}
    assert steps_note(choice, params)[1]
    assert not steps_note({**choice, "steps": params.train.steps + 1}, params)[1]  # a smoke run
    assert "smoke run" in steps_note({**choice, "steps": params.train.steps + 1}, params)[0]
    other = parse_params({"ablations": {"baseline": {}}, "preprocess": {"width": 128, "height": 64}})
    assert not steps_note(choice, other)[1] and "another setting" in steps_note(choice, other)[0]
    assert not steps_note(None, params)[1]


def test_cached_filtered_copies_shape_no_curve_unless_a_row_reads_them():
    """augment.homomorphic.variants is only read by the authors' variant (apply_to input_and_target):
    a pilot with other cached copies holds for the paper's variant, not for the authors'."""
    from uwdepth.evaluation.learning_curve import holds_for

    rows = {"baseline": {}}
    piloted = parse_params({"ablations": rows, "augment": {"homomorphic": {"variants": 4}}})
    choice = {"steps": piloted.train.steps, "setting": pilot_setting(piloted)}
    assert holds_for(choice, parse_params({"ablations": rows}))
    authors = {"homomorphic": {"apply_to": "input_and_target", "variants": 2}}
    assert not holds_for({"setting": pilot_setting(parse_params({"ablations": rows, "augment": authors}))},
                         parse_params({"ablations": rows, "augment": {**authors, "homomorphic": {
                             **authors["homomorphic"], "variants": 3}}}))


def test_the_figure_is_drawn_from_the_pilots_curves(tmp_path):
    from uwdepth.evaluation.figures import learning_curve_figure

    for seed in (0, 1):
        folder = tmp_path / "curves" / f"s{seed}" / "plots" / "metrics" / "val"
        folder.mkdir(parents=True)
        folder.joinpath("abs_rel.tsv").write_text("timestamp\tstep\tabs_rel\n" + "".join(
            f"0\t{s}\t{0.2 - s / 1e4 + seed / 100}\n" for s in range(100, 1100, 100)))
    choice = {"seeds": [0, 1], "steps": 800, "plateau": 800, "pilot_steps": 1000, "val_every": 100,
              "seed_spread": 0.007, "reason": "the val curve flattens at 800 steps"}
    caption = learning_curve_figure(tmp_path / "curves", choice, tmp_path)
    assert (tmp_path / "learning_curve.png").stat().st_size > 1000 and "800 steps" in caption


def test_a_long_flat_stretch_of_a_curve_that_falls_again_later_is_not_a_plateau():
    values = np.concatenate([np.linspace(0.2, 0.15, 8), np.full(8, 0.15), np.linspace(0.15, 0.1, 16)])
    seeds = np.stack([values, values + 0.004], axis=1)
    flat_only = choose_steps(curves(seeds[:16]), budget=10_000)  # cut before the fall: the stretch looks flat
    assert flat_only.plateau is not None and flat_only.plateau <= 1600
    whole = choose_steps(curves(seeds), budget=10_000)  # the fall after it is still to gain
    assert whole.plateau is None or whole.plateau > 1600


def _plan(budget_minutes: float, spread_offsets=(0.0, 0.004, 0.002)):
    from uwdepth.evaluation.learning_curve import seed_count

    table = curves(decaying(24, tau=300, offsets=spread_offsets))
    choice = choose_steps(table, budget=1400)
    return choice, seed_count(table, choice, layout_abs_rel=0.2, rows=7, seconds_per_seed_step=0.1,
                              train_minutes=budget_minutes)


def test_the_seed_count_is_the_fewest_with_the_power_and_fits_the_budget():
    choice, plan = _plan(600)
    assert plan["steps"] == choice.steps and plan["seeds"] >= 3
    assert plan["seeds"] <= plan["most_in_budget"] == int(600 * 60 / (7 * choice.steps * 0.1))
    assert plan["claim_0"]["reached"] and plan["val_difference"] < 0  # the curve ends below the map's 0.2


def test_a_budget_below_three_seeds_buys_them_with_fewer_steps():
    choice, plan = _plan(2 * 7 * choice_steps() * 0.1 / 60)
    assert plan["steps"] < choice.steps and plan["most_in_budget"] >= 3 and plan["seeds"] == 3
    assert plan["steps"] % 100 == 0 and "so that 3 seeds fit" in plan["reason"]


def choice_steps() -> int:
    return choose_steps(curves(decaying(24, tau=300, offsets=(0.0, 0.004, 0.002))), budget=1400).steps
