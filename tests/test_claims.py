"""Verdicts on the paper's claims: paired differences, the run-level t interval, the five-way rule,
and claim (0), the precondition."""

import itertools
import math

import numpy as np
import pandas as pd
import pytest

from uwdepth.evaluation.claims import (
    CLAIMS,
    NOT_JUDGED,
    NOT_LEARNED,
    NOT_SHOWN,
    Claim,
    compare,
    evaluate_claims,
    evaluate_precondition,
    paired_differences,
    run_level_interval,
    t_quantile_975,
    verdict,
)


def table(values: np.ndarray, metric="abs_rel", scenes=1) -> pd.DataFrame:
    """A per-frame table: values [seeds, frames] under runs s0.. and ids <scene>/f.. (frames dealt
    to `scenes` scenes in turn)."""
    rows = [{"run": f"s{s}", "id": f"scene{f % scenes}/f{f}", metric: values[s, f]}
            for s, f in itertools.product(range(values.shape[0]), range(values.shape[1]))]
    return pd.DataFrame(rows)


def test_paired_differences_match_seeds_and_frames_and_skip_undefined():
    a = np.array([[1.0, 2.0, np.nan], [3.0, 4.0, 5.0]])
    b = np.array([[1.5, 2.0, 9.0], [3.0, 5.0, 6.0]])
    before, after = table(a), table(b)
    after = after[~((after.run == "s1") & (after.id == "scene0/f0"))]  # one frame missing for one seed
    diff = paired_differences(before, after.sample(frac=1, random_state=0), "abs_rel")  # order must not matter
    np.testing.assert_allclose(diff.to_numpy(), [[0.0], [1.0]])  # only f1 is defined everywhere


@pytest.mark.parametrize("df, expected", [(1, 12.706), (2, 4.303), (11, 2.201), (40, 2.021), (1000, 1.962)])
def test_t_quantiles(df, expected):
    assert t_quantile_975(df) == pytest.approx(expected, abs=2e-3)


def test_the_interval_is_a_t_interval_over_seeds():
    per_seed = np.array([0.01, 0.03, 0.02])
    low, high = run_level_interval(per_seed)
    half = 4.303 * np.std(per_seed, ddof=1) / math.sqrt(3)  # by hand: df = 2
    assert (low, high) == pytest.approx((0.02 - half, 0.02 + half))
    assert run_level_interval(np.array([0.5])) == (-math.inf, math.inf)  # one seed: no spread to measure


@pytest.mark.parametrize("low, high, direction, paper, expected", [
    (-0.3, -0.1, -1, None, "reproduced"), (0.1, 0.3, -1, None, "contradicted"), (0.1, 0.3, +1, None, "reproduced"),
    (-0.3, -0.1, +1, None, "contradicted"), (-0.1, 0.2, -1, None, "inconclusive"),
    (-0.1, 0.2, -1, -0.15, "smaller than the paper's"), (-0.1, 0.2, -1, -0.05, "inconclusive"),
    (-0.1, 0.2, +1, 0.3, "smaller than the paper's"),
    # size: holding the paper's effect, or beyond it, is full size; short of it, smaller
    (-0.6, -0.1, -1, -0.5, "reproduced"), (-0.8, -0.6, -1, -0.5, "reproduced"),
    (-0.3, -0.1, -1, -0.5, "reproduced, smaller than the paper's"),
    (0.1, 0.3, +1, 0.2, "reproduced"), (0.05, 0.15, +1, 0.3, "reproduced, smaller than the paper's"),
])
def test_five_way_verdict_rule(low, high, direction, paper, expected):
    assert verdict(low, high, direction, paper) == expected


def test_correlated_frames_do_not_narrow_the_interval():
    """Frames that only repeat a seed's value add no information: the interval is the seeds'."""
    per_seed = np.array([-0.02, 0.01, 0.04])
    base = np.full((3, 60), 0.2)
    after = table(base + per_seed[:, None])
    result = compare(table(base), after, Claim("x", "x", "abs_rel", ("a", "b"), -1, (0.2, 0.1)))
    low, high = run_level_interval(per_seed)
    assert (result["ci_low"], result["ci_high"]) == pytest.approx((low, high))
    assert result["detectable_effect"] == pytest.approx((high - low) / 2)


def test_clear_effects_noise_and_effects_smaller_than_the_papers():
    rng = np.random.default_rng(0)
    base = rng.uniform(0.1, 0.3, (3, 60))
    better = table(base - 0.05 + rng.normal(0, 0.01, base.shape))
    noise = table(base + rng.normal(0, 0.001, base.shape))
    paper_halves = Claim("f", "t", "abs_rel", ("a", "b"), -1, (0.2, 0.1))  # the paper: -50 %
    paper_quarter = Claim("f", "t", "abs_rel", ("a", "b"), -1, (0.2, 0.15))  # -25 %: about the -0.05 here
    assert compare(table(base), better, paper_quarter)["verdict"] == "reproduced"
    assert compare(table(base), better, paper_halves)["verdict"] == "reproduced, smaller than the paper's"
    assert compare(table(base), better, Claim("f", "t", "abs_rel", ("a", "b"), +1))["verdict"] == "contradicted"
    small = compare(table(base), noise, paper_halves)
    assert small["ci_low"] < 0 < small["ci_high"] and small["verdict"] == "smaller than the paper's"
    assert small["paper_effect"] == pytest.approx(-0.5) and small["seeds"] == 3 and small["frames"] == 60
    assert compare(table(base), noise, Claim("f", "t", "abs_rel", ("a", "b"), -1))["verdict"] == "inconclusive"


def test_per_scene_differences():
    base = np.zeros((2, 6))
    after = base + np.array([0.1, 0.3] * 3)  # scene0 frames +0.1, scene1 frames +0.3
    result = compare(table(base, scenes=2), table(after, scenes=2), Claim("x", "x", "abs_rel", ("a", "b"), -1))
    assert result["per_scene"] == pytest.approx({"scene0": 0.1, "scene1": 0.3})


def test_claims_need_both_rows_and_report_undefined_metrics():
    rows = {"alpha": table(np.ones((2, 5)), "bg_ratio"), "lvw": table(np.full((2, 5), np.nan), "bg_ratio")}
    claims = [Claim("c", "LVW raises the background error", "bg_ratio", ("alpha", "lvw"), +1),
              Claim("b", "L_corr lowers AbsRel", "abs_rel", ("alpha", "corr"), -1)]
    (only,) = evaluate_claims(rows, claims)
    assert only["verdict"] == "inconclusive" and only["delta_mean"] is None and "no frame" in only["note"]


def test_background_claims_are_judged_on_bg_ratio_and_every_claim_has_the_papers_effect():
    assert {c.metric for c in CLAIMS if "background" in c.text} == {"bg_ratio"}
    assert all(c.paper_effect is not None for c in CLAIMS)
    full_absrel = next(c for c in CLAIMS if c.key == "f" and c.metric == "abs_rel")
    assert full_absrel.paper_effect == pytest.approx(-0.2217, abs=1e-4)  # 0.203 -> 0.158


def test_a_prior_without_seeds_is_compared_with_every_seed():
    prior = table(np.array([[0.2, 0.3, 0.4]])).assign(run="average_scene")
    network = table(np.array([[0.1, 0.2, 0.3], [0.15, 0.25, 0.35]]))
    np.testing.assert_allclose(paired_differences(prior, network, "abs_rel").to_numpy(), [[-0.1] * 3, [-0.05] * 3])


def test_the_papers_table_shows_its_own_switches_for_rows_this_run_did_not_train():
    from uwdepth.config import AugmentConfig, LossConfig
    from uwdepth.evaluation import report

    metrics = {k: 0.1 for k in report.COLUMNS}
    evals = {"baseline": {"mean": metrics, "std": metrics, "seeds": {"0": {}}}}
    frame = report.ablation_frame(evals, {"baseline": (LossConfig(alpha=0.15), AugmentConfig())}, None)
    paper = report.ablation_markdown(frame, 1).split("## The paper")[1]
    rows = {line.split(" | ")[0].strip("| "): line.split(" | ")[1:5] for line in paper.splitlines() if line.startswith("| ")}
    assert rows["lvw_aug"] == ["", "x", "x", "0.10"] and rows["corr_aug"] == ["x", "", "x", "0.10"]
    assert rows["full"] == ["x", "x", "x", "0.10"] and rows["baseline"] == ["", "", "", "0.15"]
    assert rows["uwnet"] == ["", "", "", ""]


def test_claim_zero_holds_only_where_the_baseline_clearly_beats_the_layout():
    rng = np.random.default_rng(1)
    layout = table(np.full((1, 40), 0.2))  # the average-scene map: one run, compared with every seed
    layout = layout.assign(rmse=1.0, run="average_scene")  # as the priors' per-frame table names it
    better = table(0.15 + rng.normal(0, 0.005, (3, 40))).assign(rmse=0.8)
    worse = table(0.25 + rng.normal(0, 0.005, (3, 40))).assign(rmse=1.2)
    tied = table(0.2 + rng.normal(0, 0.02, (3, 40))).assign(rmse=1.0)
    assert [c["verdict"] for c in evaluate_precondition({"average_scene": layout, "baseline": better})] == ["holds"] * 2
    assert [c["verdict"] for c in evaluate_precondition({"average_scene": layout, "baseline": worse})] == ["fails"] * 2
    assert evaluate_precondition({"average_scene": layout, "baseline": tied})[0]["verdict"] == "fails"
    assert evaluate_precondition({"baseline": better}) == []  # no ground truth for a layout: not judged
    one_seed = better[better["run"] == "s0"]
    assert {c["verdict"] for c in evaluate_precondition({"average_scene": layout, "baseline": one_seed})} == {
        "not judged"}  # one seed: no interval, so neither holds nor fails


def test_every_verdict_carries_the_note_where_claim_zero_did_not_hold():
    from uwdepth.evaluation.claims import with_precondition

    claim = {"claim": "(a) x", "verdict": "reproduced"}
    held = [{"claim": "(0) x", "verdict": "holds", "ci_low": -0.2}, {"claim": "(0) y", "verdict": "holds", "ci_low": -0.1}]
    worse = [held[0], {"claim": "(0) y", "verdict": "fails", "ci_low": 0.01}]
    not_shown = [held[0], {"claim": "(0) y", "verdict": "fails", "ci_low": -0.01}]
    assert with_precondition([claim], held) == [*held, claim]
    assert with_precondition([claim], worse)[-1]["caveat"] == NOT_LEARNED
    assert with_precondition([claim], not_shown)[-1]["caveat"] == NOT_SHOWN
    assert with_precondition([claim], [])[-1]["caveat"] == NOT_JUDGED  # not judged is not held
    unjudged = [{"claim": "(0) x", "verdict": "not judged", "ci_low": None}] * 2
    assert with_precondition([claim], unjudged)[-1]["caveat"] == NOT_JUDGED


def test_the_report_leads_with_claim_zero_and_marks_every_verdict_of_a_run_that_did_not_learn():
    from uwdepth.evaluation import report
    from uwdepth.evaluation.claims import with_precondition

    layout = table(np.full((1, 20), 0.2)).assign(run="average_scene", rmse=1.0)
    tied = table(0.2 + np.random.default_rng(2).normal(0, 0.02, (3, 20))).assign(rmse=1.0)
    precondition = evaluate_precondition({"average_scene": layout, "baseline": tied})
    claim = compare(table(np.full((3, 20), 0.2)), table(np.full((3, 20), 0.1)), Claim("f", "t", "abs_rel", ("a", "b"), -1))
    claims = with_precondition([{"claim": "(f) t", "metric": "abs_rel", "rows": ["a", "b"], **claim}], precondition)
    from uwdepth.config import AugmentConfig, LossConfig

    metrics = {k: 0.1 for k in report.COLUMNS}
    frame = report.ablation_frame({"baseline": {"mean": metrics, "std": metrics, "seeds": {"0": {}}}},
                                  {"baseline": (LossConfig(alpha=0.15), AugmentConfig())}, None)
    text = report.ablation_document(frame, 3, claims, [], {}, uwnet_skipped=None,
                                    steps_text="The rows trained 5 steps.")
    first = text.split("## This run")[0]
    assert "(0) the baseline beats the average-scene map in AbsRel: **fails**" in first
    assert "**Not shown**" in first and "The rows trained 5 steps." in first  # the tie's interval holds 0
    assert f"**reproduced** ({NOT_SHOWN})" in report.claims_markdown(claims)
