"""The comparison rows beside the trained ones, in one registry: the start, UW-Net, the priors and
the average-scene map. Each entry says what the row is called, the dvc.yaml stage that scores it,
where its scores are, how it is scored and where Table I puts it. The reserved row names
(uwdepth.config), the report's table (uwdepth.evaluation.report), the report stage and the
evaluate stages read it, and a test keeps dvc.yaml's evaluate stages equal to it.

Adding a row of predictions that needs no training (a zero-shot network, another prior) is an
entry here with ``predictor`` naming its function (docs/developing.md#adding-a-comparison-row)."""

from __future__ import annotations

from dataclasses import dataclass

SEEDS, PREDICTION = "seeds", "prediction"


@dataclass(frozen=True)
class Comparison:
    """One comparison row.

    name: its name in Table I, reports/ablation.csv and data/eval/<report>/per_frame.csv's run
    column, and a name no trained row may take. label: Table I's method cell. stage: the dvc.yaml
    stage that scores it, writing reports/eval/<report>.json. kind: SEEDS, a trained network whose
    report holds the mean and std over its seeds, or PREDICTION, one prediction per test frame and
    no training, under the report's ``rows``. before: Table I puts it before the trained rows (else
    after them). paper_row: its Table I row in the paper, if any. predictor: for a PREDICTION row
    the evaluate_priors stage does not compute itself, "module:function" of a function
    ``(frames [N,H,W,3] uint8, weights folder) -> disparity [N,H,W]``, and the params key
    ``eval.zero_shot.<name>`` names its weights folder (null: the row is skipped)."""

    name: str
    label: str
    stage: str
    report: str
    kind: str
    before: bool = False
    paper_row: str | None = None
    predictor: str | None = None


COMPARISONS = (
    Comparison("start", "start", "evaluate_start", "start", SEEDS, before=True),
    Comparison("uwnet", "uwnet", "evaluate_uwnet", "uwnet", SEEDS, paper_row="uwnet"),
    Comparison("ulap", "ULAP prior", "evaluate_priors", "priors", PREDICTION),
    Comparison("mip", "MIP prior", "evaluate_priors", "priors", PREDICTION),
    Comparison("udcp", "UDCP prior", "evaluate_priors", "priors", PREDICTION),
    Comparison("constant", "constant depth", "evaluate_priors", "priors", PREDICTION),
    Comparison("average_scene", "average scene (mean train GT)", "evaluate_priors", "priors", PREDICTION),
    Comparison("depth_anything", "Depth Anything V2 (zero-shot)", "evaluate_priors", "priors", PREDICTION,
               predictor="uwdepth.models.foundation:predict_disparity"),
)
BY_NAME = {c.name: c for c in COMPARISONS}
# Names a trained row may not take: the comparisons', their reports', and the starts' folder.
RESERVED_NAMES = frozenset({"pretrain", *BY_NAME, *(c.report for c in COMPARISONS)})


def reports() -> tuple[str, ...]:
    """The reports/eval/<report>.json files the comparisons are scored in, each once, in order."""
    return tuple(dict.fromkeys(c.report for c in COMPARISONS))


def zero_shot() -> tuple[Comparison, ...]:
    """The PREDICTION rows scored by a predictor function of their own."""
    return tuple(c for c in COMPARISONS if c.predictor is not None)


def predictor(comparison: Comparison):
    """The function comparison.predictor names, imported when a row is scored: a zero-shot row's
    extra (transformers, say) is needed only where its weights are given."""
    import importlib

    module, function = comparison.predictor.split(":")
    return getattr(importlib.import_module(module), function)
