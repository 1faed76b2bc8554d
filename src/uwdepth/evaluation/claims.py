"""A verdict for each of the paper's claims: the measured difference, a run-level interval, and the
paper's own effect beside it.

Every claim compares two rows of Table I on one metric. The unit of replication is the training
run: seed s of both rows trains from the same start (the fixed start, or with train.init_from:
null in-air start s, itself trained with seed s) with the same batch order and augmentation draws,
so the pair (row A seed s, row B seed s) is one paired observation (whose spread includes the
start's own where each seed has its own), and the consecutive test frames of a scene are not
independent of each other. Each seed's difference is the mean over test frames
of (second row - first row); the 95 % interval is a t interval over those per-seed differences
with seeds - 1 degrees of freedom.

Five verdicts, each with the paper's own effect (its Table I change, relative, applied to the
first row's mean here) as the yardstick of size:

- *reproduced*: the interval excludes 0 on the paper's side and holds the paper's effect, or lies
  beyond it;
- *reproduced, smaller than the paper's*: it excludes 0 on the paper's side and lies short of the
  paper's effect;
- *contradicted*: it excludes 0 on the other side;
- *smaller than the paper's*: it holds 0 but excludes the paper's effect: an effect that large
  would have shown;
- *inconclusive*: otherwise.

Before them, claim (0), the precondition: the baseline beats the average-scene map (the training
split's mean depth map), in AbsRel and in RMSE, with the same interval. It *holds* where the interval
excludes 0 on the baseline's side, *fails* where it does not (inconclusive included), and is *not
judged* where there is no interval (one seed) or nothing to judge (no baseline, no ground truth): a
network that does not beat the layout has not learned depth, and every other verdict of a run where
claim (0) did not hold carries a caveat saying which of the two it was.

The primary claims are those in AbsRel, (a), (b), (c), (d) and (f) (docs/preregistration.md):
each has the two-sided p of its t test over seeds and Holm's adjusted p over the five, and a
verdict after Holm, which is the verdict above where Holm rejects at 5 % and *inconclusive after
Holm* where the interval excludes 0 but Holm does not reject. The other claims are secondary and
uncorrected; claim (0) is the gate before all of them.

Claims about the background are judged on bg_ratio (mean background disparity over the median
disparity of pixels with ground truth), not on BGerror: BGerror is a mean disparity and moves
with a monocular network's arbitrary global scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uwdepth import paper
from uwdepth.evaluation.power import holm, t_two_sided_p

VERDICTS = ("reproduced", "reproduced, smaller than the paper's", "contradicted", "smaller than the paper's",
            "inconclusive")
PRECONDITION_VERDICTS = ("holds", "fails", "not judged")
NOT_LEARNED = "the networks did not beat the layout in this run"
NOT_SHOWN = "the networks were not shown to beat the layout in this run"
NOT_JUDGED = "claim (0) was not judged in this run: whether the networks beat the layout is unknown"

# Two-sided 95 % quantiles of Student's t by degrees of freedom (larger df: Cornish-Fisher below).
T_975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
         10: 2.228, 12: 2.179, 15: 2.131, 20: 2.086, 30: 2.042}


def t_quantile_975(df: int) -> float:
    """The 0.975 quantile of Student's t with df degrees of freedom (to 3 decimals)."""
    if df in T_975:
        return T_975[df]
    if df < 30:
        below = max(k for k in T_975 if k < df)
        above = min(k for k in T_975 if k > df)
        w = (1 / below - 1 / df) / (1 / below - 1 / above)  # interpolate in 1/df, where t is nearly linear
        return T_975[below] + w * (T_975[above] - T_975[below])
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


@dataclass(frozen=True)
class Claim:
    """``rows[1]`` against ``rows[0]`` on ``metric``; direction -1 means the paper says it goes down.
    paper: the metric's two values in the paper's Table I (first row, second row), when it gives them."""

    key: str
    text: str
    metric: str
    rows: tuple[str, str]
    direction: int
    paper: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.paper is not None and (self.paper[1] - self.paper[0]) * self.direction < 0:
            raise ValueError(f"claim ({self.key}) {self.text}: the paper's values go against its direction")

    @property
    def paper_effect(self) -> float | None:
        """The paper's change, relative to its first row: (second - first) / first."""
        return None if self.paper is None else (self.paper[1] - self.paper[0]) / self.paper[0]


def from_table(key: str, text: str, metric: str, rows: tuple[str, str], direction: int) -> Claim:
    """A claim whose paper effect is Table I's (uwdepth.paper): the metric's values in its two rows,
    and for a bg_ratio claim the paper's BGerror, the only background figure it gives."""
    return Claim(key, text, metric, rows, direction, paper.pair(rows, "bg_error" if metric == "bg_ratio" else metric))


CLAIMS = (
    from_table("a", "alpha 0.1 beats 0.15 in AbsRel", "abs_rel", ("baseline", "alpha"), -1),
    from_table("a", "alpha 0.1 beats 0.15 in RMSE", "rmse", ("baseline", "alpha"), -1),
    from_table("b", "L_corr lowers AbsRel", "abs_rel", ("alpha", "corr"), -1),
    from_table("c", "LVW lowers AbsRel", "abs_rel", ("alpha", "lvw"), -1),
    from_table("c", "LVW raises the background's depth error (bg_ratio)", "bg_ratio", ("alpha", "lvw"), +1),
    from_table("d", "homomorphic augmentation lowers AbsRel", "abs_rel", ("alpha", "aug"), -1),
    from_table("e", "L_corr + LVW lowers the background error against LVW alone (bg_ratio)", "bg_ratio",
               ("lvw", "corr_lvw"), -1),
    from_table("f", "the full method beats the baseline in AbsRel", "abs_rel", ("baseline", "full"), -1),
    from_table("f", "the full method beats the baseline in RMSE", "rmse", ("baseline", "full"), -1),
    from_table("f", "the full method beats the baseline on the background (bg_ratio)", "bg_ratio",
               ("baseline", "full"), -1),
)


# Beside claim (c), explanatory only: LVW with its weights at mean 1 per image, which keeps the
# reprojection term's size against smoothness (the paper's LVW effect as the yardstick).
LVW_CONTROL = (
    Claim("c, control", "LVW at mean-1 weights lowers AbsRel", "abs_rel", ("alpha", "lvw_control"), -1,
          paper.pair(("alpha", "lvw"), "abs_rel")),
    Claim("c, control", "LVW at mean-1 weights raises the background error (bg_ratio)", "bg_ratio",
          ("alpha", "lvw_control"), +1, paper.pair(("alpha", "lvw"), "bg_error")),
)


def paired_differences(before: pd.DataFrame, after: pd.DataFrame, metric: str) -> pd.DataFrame:
    """after - before per (seed, frame), over the seeds and frames both rows have and where the
    metric is defined in both (BGerror and bg_ratio need background). Frames are the table's ``id``
    column (``<scene>/<frame>``), seeds its ``run`` column; a row with a single run (a prior, which
    has no seed) is compared with every seed of the other. Returns [seeds, frames] (possibly empty)."""
    a = before.pivot_table(index="run", columns="id", values=metric, aggfunc="first")
    b = after.pivot_table(index="run", columns="id", values=metric, aggfunc="first")
    if len(a) == 1 and a.index[0] not in b.index:
        a = pd.DataFrame(np.repeat(a.to_numpy(), len(b), axis=0), index=b.index, columns=a.columns)
    elif len(b) == 1 and b.index[0] not in a.index:
        b = pd.DataFrame(np.repeat(b.to_numpy(), len(a), axis=0), index=a.index, columns=b.columns)
    seeds = a.index.intersection(b.index)
    frames = a.columns.intersection(b.columns)
    a, b = a.loc[seeds, frames].astype(float), b.loc[seeds, frames].astype(float)
    defined = np.isfinite(a.to_numpy()).all(0) & np.isfinite(b.to_numpy()).all(0)
    return (b - a).loc[:, defined]


def run_level_interval(per_seed: np.ndarray, level_quantile: float | None = None) -> tuple[float, float]:
    """95 % t interval of the mean of per-seed differences [seeds] (df = seeds - 1). With one seed
    there is no spread to measure: the interval is unbounded."""
    n = len(per_seed)
    mean = float(np.mean(per_seed))
    if n < 2:
        return -math.inf, math.inf
    half = (level_quantile or t_quantile_975(n - 1)) * float(np.std(per_seed, ddof=1)) / math.sqrt(n)
    return mean - half, mean + half


def verdict(low: float, high: float, direction: int, paper_absolute: float | None = None) -> str:
    """The five-way verdict of an interval (see the module docstring); paper_absolute: the paper's
    effect in this metric's units here, or None when the paper gives none (then no size is judged)."""
    if low > 0 or high < 0:
        if (low > 0) != (direction > 0):
            return "contradicted"
        # the interval's end nearer the paper's effect: beyond it, or holding it, counts as full size
        reach = high if direction > 0 else -low
        if paper_absolute is None or reach >= abs(paper_absolute):
            return "reproduced"
        return "reproduced, smaller than the paper's"
    if paper_absolute is not None and not low <= paper_absolute <= high:
        return "smaller than the paper's"
    return "inconclusive"


def precondition_verdict(low: float, high: float, direction: int) -> str:
    """Claim (0)'s verdict: holds only where the interval excludes 0 on the claimed side; not judged
    without a bounded interval (one seed)."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return "not judged"
    return "holds" if (high < 0 if direction < 0 else low > 0) else "fails"


def _scene(frame_id: str) -> str:
    return frame_id.split("/")[0]


def compare(before: pd.DataFrame, after: pd.DataFrame, claim: Claim) -> dict:
    """The claim's measured difference, run-level interval, per-scene differences, the smallest effect
    the run could detect (the interval's half-width) and its verdict."""
    diff = paired_differences(before, after, claim.metric)
    if diff.size == 0:
        return {"delta_mean": None, "ci_low": None, "ci_high": None, "verdict": "inconclusive",
                "seeds": int(diff.shape[0]), "frames": 0, "per_scene": {}, "detectable_effect": None,
                "paper_effect": claim.paper_effect, "note": f"no frame where both rows define {claim.metric}"}
    per_seed = diff.mean(axis=1).to_numpy()
    low, high = run_level_interval(per_seed)
    compared = before["id"].isin(diff.columns) & (before["run"].isin(diff.index) | (before["run"].nunique() == 1))
    reference = float(before.loc[compared, claim.metric].astype(float).mean())
    paper_absolute = None if claim.paper_effect is None else claim.paper_effect * reference
    per_scene = diff.T.groupby(_scene).mean().T.mean(axis=0)  # mean over the scene's frames, then seeds
    finite = math.isfinite(low) and math.isfinite(high)
    return {"delta_mean": float(per_seed.mean()), "delta_relative": float(per_seed.mean()) / reference if reference else None,
            "ci_low": low if finite else None, "ci_high": high if finite else None,
            "interval": f"95 % t over {len(per_seed)} seeds (df {len(per_seed) - 1})",
            "verdict": verdict(low, high, claim.direction, paper_absolute),
            "per_seed": [float(x) for x in per_seed], "per_scene": {k: float(v) for k, v in per_scene.items()},
            "detectable_effect": (high - low) / 2 if finite else None,  # the smallest observed one excluding 0
            "paper_effect": claim.paper_effect, "paper_effect_here": paper_absolute, "first_row_mean": reference,
            "seeds": int(diff.shape[0]), "frames": int(diff.shape[1])}


def evaluate_claims(per_frame: dict[str, pd.DataFrame], claims=CLAIMS) -> list[dict]:
    """Every claim whose two rows were evaluated. per_frame: row name -> its per-frame table."""
    out = []
    for claim in claims:
        if not all(r in per_frame for r in claim.rows):
            continue
        result = compare(per_frame[claim.rows[0]], per_frame[claim.rows[1]], claim)
        out.append({"claim": f"({claim.key}) {claim.text}", "metric": claim.metric, "rows": list(claim.rows),
                    "paper_direction": "lower" if claim.direction < 0 else "higher", **result})
    return out


# Claim (0): a network that does not beat the mean layout has not learned depth.
PRECONDITION = (
    Claim("0", "the baseline beats the average-scene map in AbsRel", "abs_rel", ("average_scene", "baseline"), -1),
    Claim("0", "the baseline beats the average-scene map in RMSE", "rmse", ("average_scene", "baseline"), -1),
)


def evaluate_precondition(per_frame: dict[str, pd.DataFrame]) -> list[dict]:
    """Claim (0) on both metrics, verdict holds or fails. per_frame: needs "average_scene" and
    "baseline"; [] without either (no ground truth, or a run without the baseline)."""
    results = evaluate_claims(per_frame, PRECONDITION)
    for result, claim in zip(results, PRECONDITION):
        low = -math.inf if result["ci_low"] is None else result["ci_low"]
        high = math.inf if result["ci_high"] is None else result["ci_high"]
        result["verdict"] = precondition_verdict(low, high, claim.direction)
    return results


def with_precondition(claims: list[dict], precondition: list[dict]) -> list[dict]:
    """Claim (0) first, then the claims, each with a caveat where claim (0) did not hold on every
    metric: NOT_LEARNED where it failed with the baseline worse than the layout (its interval beyond 0
    on the wrong side), NOT_SHOWN where it failed with an interval holding 0, NOT_JUDGED where it
    could not be judged."""
    verdicts = {c["verdict"] for c in precondition}
    worse = any(c["verdict"] == "fails" and c["ci_low"] is not None and c["ci_low"] > 0 for c in precondition)
    caveat = (NOT_LEARNED if worse else NOT_SHOWN if "fails" in verdicts
              else NOT_JUDGED if not precondition or "not judged" in verdicts else None)
    noted = [c if caveat is None else {**c, "caveat": caveat} for c in claims]
    return [*precondition, *noted]


PRIMARY_METRIC = "abs_rel"  # the registered primaries: every claim in AbsRel
AFTER_HOLM = "inconclusive after Holm"


def p_value(per_seed: list[float] | None) -> float:
    """Two-sided p of the t test over seeds that the difference is 0; NaN below two seeds."""
    if not per_seed or len(per_seed) < 2:
        return math.nan
    sd = float(np.std(per_seed, ddof=1))
    mean = float(np.mean(per_seed))
    if sd == 0:
        return 0.0 if mean != 0 else 1.0
    return t_two_sided_p(mean / (sd / math.sqrt(len(per_seed))), len(per_seed) - 1)


def with_holm(claims: list[dict]) -> list[dict]:
    """Each claim with its p; the primaries (PRIMARY_METRIC) also with Holm's adjusted p over them and
    the verdict after Holm (module docstring). Claim (0) passes through unchanged."""
    primary = {i: p_value(c.get("per_seed")) for i, c in enumerate(claims)
               if c["metric"] == PRIMARY_METRIC and not c["claim"].startswith("(0)")}
    adjusted = holm({str(i): p for i, p in primary.items()})
    out = []
    for i, c in enumerate(claims):
        if c["claim"].startswith("(0)"):
            out.append(c)
        elif i in primary:
            a = adjusted[str(i)]
            excludes_zero = c["verdict"] in VERDICTS[:3]
            after = c["verdict"] if a["rejected"] or not excludes_zero else AFTER_HOLM
            out.append({**c, "primary": True, "p": a["p"], "p_holm": a["p_holm"], "verdict_holm": after})
        else:
            out.append({**c, "primary": False, "p": p_value(c.get("per_seed"))})
    return out


def table_verdicts(tables: dict[str, pd.DataFrame], average: pd.DataFrame) -> tuple[list[dict], list[dict]]:
    """Every verdict of a run: claim (0) against the average-scene map (when its frames are given),
    then the claims with Holm over the primaries; and the explanatory checks (LVW_CONTROL), under the
    same claim (0). tables: each row's per-frame table by name; average: the average-scene map's."""
    precondition = evaluate_precondition({"average_scene": average, **tables}) if len(average) else []
    claims = with_holm(with_precondition(evaluate_claims(tables), precondition))
    checks = with_holm(with_precondition(evaluate_claims(tables, LVW_CONTROL), precondition)[len(precondition):])
    return claims, checks


def verdict_counts(claims: list[dict]) -> dict[str, int]:
    """How many claims took each verdict, claim (0)'s first."""
    return {v: sum(c["verdict"] == v for c in claims) for v in (*PRECONDITION_VERDICTS, *VERDICTS)}
