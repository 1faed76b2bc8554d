"""The seed count's statistics: Student's t without SciPy, the power of the t test over seeds, the
power rule and Holm's step-down."""

import math

import numpy as np
import pytest

from uwdepth.evaluation.claims import AFTER_HOLM, T_975, p_value, with_holm
from uwdepth.evaluation.power import holm, seeds_for_power, t_power, t_quantile, t_two_sided_p


@pytest.mark.parametrize("df", sorted(T_975))
def test_the_t_quantiles_agree_with_the_table(df):
    assert t_quantile(0.05, df) == pytest.approx(T_975[df], abs=2e-3)
    assert t_two_sided_p(T_975[df], df) == pytest.approx(0.05, abs=2e-4)


def test_t_tends_to_the_normal_and_is_symmetric():
    assert t_two_sided_p(1.959964, 10_000) == pytest.approx(0.05, abs=1e-3)
    assert t_two_sided_p(-2.5, 7) == t_two_sided_p(2.5, 7)
    assert t_two_sided_p(0.0, 3) == pytest.approx(1.0)


def test_the_power_matches_the_textbook_figure():
    # one-sample t, effect 1 sd, n = 10, two-sided 5 %: 0.803 (Cohen's tables)
    assert t_power(1.0, 1.0, 10) == pytest.approx(0.803, abs=0.006)
    assert t_power(0.0, 1.0, 10) == pytest.approx(0.05, abs=0.003)  # no effect: the test's size
    assert t_power(1.0, 1.0, 5) < t_power(1.0, 1.0, 10) < t_power(1.0, 1.0, 20)


def test_the_rule_takes_the_fewest_seeds_that_reach_80_percent_within_the_budget():
    rule = seeds_for_power(1.0, 1.0, most=20)
    assert rule["seeds"] == rule["needed"] == 10 and rule["reached"] and rule["power"] >= 0.8
    capped = seeds_for_power(1.0, 1.0, most=6)
    assert capped["seeds"] == 6 and not capped["reached"] and capped["power"] < 0.8
    assert seeds_for_power(10.0, 1.0, most=20)["seeds"] == 3  # never fewer than three


def test_holm_steps_down_and_stays_monotone():
    out = holm({"a": 0.01, "b": 0.04, "c": 0.03})
    assert [out[k]["p_holm"] for k in "acb"] == pytest.approx([0.03, 0.06, 0.06])
    assert out["a"]["rejected"] and not out["b"]["rejected"] and not out["c"]["rejected"]


def _claim(text, metric, per_seed, verdict):
    return {"claim": text, "metric": metric, "per_seed": per_seed, "verdict": verdict}


def test_only_the_abs_rel_claims_are_corrected_and_a_lost_rejection_reads_so():
    strong, weak = [0.01, 0.011, 0.012, 0.01], [0.01, -0.002, 0.02, 0.004]
    claims = [_claim("(0) gate", "abs_rel", [-0.02, -0.03], "holds"),
              _claim("(a) x", "abs_rel", strong, "contradicted"),
              _claim("(b) y", "abs_rel", weak, "contradicted"),
              _claim("(f) z", "rmse", weak, "contradicted")]
    out = with_holm(claims)
    assert out[0] == claims[0]
    assert out[1]["primary"] and out[1]["verdict_holm"] == "contradicted"
    assert out[2]["p_holm"] == pytest.approx(max(2 * p_value(strong), p_value(weak)))  # the larger p of two
    assert out[2]["verdict_holm"] == (AFTER_HOLM if out[2]["p_holm"] >= 0.05 else "contradicted")
    assert not out[3]["primary"] and "p_holm" not in out[3]
    assert math.isnan(p_value([0.1]))
    assert p_value(list(np.full(4, 0.2))) == 0.0
