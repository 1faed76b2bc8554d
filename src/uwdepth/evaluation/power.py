"""How many seeds a run needs: the power of the t test over seeds that every verdict uses, and
Student's t distribution for integer degrees of freedom (no SciPy in the pipeline's environment).

The rule the pilot applies (docs/preregistration.md names it before the run): the smallest seed
count, at least 3, whose two-sided 5 % one-sample t test over seeds has at least 80 % power at the
effect and spread given, capped by the most seeds the time budget holds.
"""

from __future__ import annotations

import math

import numpy as np

POWER_DRAWS = 200_000  # Monte Carlo draws per power figure: about +-0.002 at 80 %


def t_two_sided_p(t: float, df: int) -> float:
    """P(|T| >= |t|) for Student's t with integer df >= 1 (Abramowitz and Stegun 26.7.3-4)."""
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}")
    if not math.isfinite(t):
        return 0.0 if not math.isnan(t) else math.nan
    theta = math.atan(abs(t) / math.sqrt(df))
    c2 = math.cos(theta) ** 2
    if df % 2 == 1:
        term, total = math.cos(theta), 0.0
        if df > 1:
            total = term
            for k in range(1, (df - 3) // 2 + 1):
                term *= c2 * (2 * k) / (2 * k + 1)
                total += term
        inside = 2 / math.pi * (theta + math.sin(theta) * total)
    else:
        term, total = 1.0, 1.0
        for k in range(1, (df - 2) // 2 + 1):
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        inside = math.sin(theta) * total
    return float(min(1.0, max(0.0, 1.0 - inside)))


def t_quantile(p_two_sided: float, df: int) -> float:
    """The t > 0 with P(|T| >= t) = p_two_sided (bisection on t_two_sided_p)."""
    low, high = 0.0, 1.0
    while t_two_sided_p(high, df) > p_two_sided:
        high *= 2
    for _ in range(200):
        mid = (low + high) / 2
        low, high = (mid, high) if t_two_sided_p(mid, df) > p_two_sided else (low, mid)
    return (low + high) / 2


def t_power(effect: float, sd: float, n: int, alpha: float = 0.05, seed: int = 0) -> float:
    """Power of the two-sided one-sample t test of n per-seed values with true mean `effect` and
    standard deviation `sd`, at level alpha: the share of draws of the noncentral t beyond the
    critical value (Monte Carlo, seeded, so the same inputs give the same figure)."""
    if n < 2:
        return 0.0
    if sd <= 0:
        return 1.0 if effect != 0 else alpha
    rng = np.random.default_rng(seed)
    z = rng.standard_normal(POWER_DRAWS) + abs(effect) / sd * math.sqrt(n)
    chi = rng.chisquare(n - 1, POWER_DRAWS)
    t = z / np.sqrt(chi / (n - 1))
    return float(np.mean(np.abs(t) >= t_quantile(alpha, n - 1)))


def seeds_for_power(effect: float, sd: float, most: int, target: float = 0.8, fewest: int = 3,
                    *, alpha: float = 0.05) -> dict:
    """The rule of the module docstring: {"seeds", "power" at that count, "reached" (the target was
    met within `most`), "needed" (the count that meets it, or None beyond 64)}."""
    needed = next((n for n in range(fewest, 65) if t_power(effect, sd, n, alpha) >= target), None)
    seeds = max(fewest, min(most, needed if needed is not None else most))
    return {"seeds": seeds, "power": t_power(effect, sd, seeds, alpha),
            "reached": needed is not None and needed <= most, "needed": needed}


def holm(p_values: dict[str, float], alpha: float = 0.05) -> dict[str, dict]:
    """Holm's step-down over a family: per key, the adjusted p (monotone, capped at 1) and whether
    it is rejected at alpha."""
    order = sorted(p_values, key=lambda k: (math.isnan(p_values[k]), p_values[k]))
    m, running, out = len(order), 0.0, {}
    for i, key in enumerate(order):
        p = p_values[key]
        running = max(running, min(1.0, (m - i) * p)) if not math.isnan(p) else math.nan
        out[key] = {"p": p, "p_holm": running, "rejected": bool(running < alpha) if not math.isnan(running) else False}
    return out
