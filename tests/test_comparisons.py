"""The comparison rows' registry (uwdepth.comparisons) is what dvc.yaml, the reserved names, the
report and the evaluate stage read; the paper's numbers live in one module."""

import sys

import numpy as np
import yaml

from conftest import REPO
from uwdepth import comparisons, paper
from uwdepth.config import LossConfig, LvwConfig
from uwdepth.evaluation import evaluate, report
from uwdepth.evaluation.metrics import METRIC_KEYS


def test_dvc_yamls_evaluate_stages_are_the_registrys():
    """Every comparison's stage exists and writes its report; every evaluate stage but the rows' is one."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    evaluating = {name for name in stages if name.startswith("evaluate") and name != "evaluate"}
    assert evaluating == {c.stage for c in comparisons.COMPARISONS}
    for c in comparisons.COMPARISONS:
        outs = [next(iter(o)) if isinstance(o, dict) else o for o in stages[c.stage]["outs"]]
        assert f"reports/eval/{c.report}.json" in outs, c


def test_no_row_may_take_a_comparisons_name_or_report():
    assert {c.name for c in comparisons.COMPARISONS} | set(comparisons.reports()) | {"pretrain"} \
        == comparisons.RESERVED_NAMES


def test_the_table_places_and_labels_comparisons_as_the_registry_says():
    scores = {k: 0.1 for k in report.COLUMNS}
    seeded = {"mean": scores, "std": scores, "seeds": {"s0": {}, "s1": {}}}
    rows = {"baseline": (LossConfig(alpha=0.15), _augment()), "lvw_control": (LossConfig(lvw=LvwConfig(
        enabled=True, mean_one=True)), _augment())}
    frame = report.ablation_frame({"baseline": seeded, "lvw_control": seeded, "start": seeded, "uwnet": seeded}, rows,
                                  {"ulap": {"overall": scores}, "average_scene": {"overall": scores}})
    assert list(frame["method"]) == ["start", "baseline", "lvw_control", "uwnet", "ULAP prior",
                                     "average scene (mean train GT)"]
    assert list(frame["LVW"])[:3] == ["", "", "x, mean 1"]
    assert frame.loc[frame["method"] == "uwnet", "paper_abs_rel"].item() == paper.value("uwnet", "abs_rel")


def _augment():
    from uwdepth.config import AugmentConfig

    return AugmentConfig()


def test_the_switch_columns_are_the_ones_the_config_classes_declare():
    from uwdepth.config import AugmentConfig

    assert tuple(sorted(report.switch_sections(LossConfig(), AugmentConfig()))) == tuple(sorted(paper.SWITCH_COLUMNS))


def test_the_papers_table_has_its_columns_and_each_claim_reads_it():
    from uwdepth.evaluation.claims import CLAIMS

    assert paper.COLUMNS == (*METRIC_KEYS, "bg_error")
    assert all(len(values) == len(paper.COLUMNS) for values in paper.TABLE.values())
    for claim in CLAIMS:
        metric = "bg_error" if claim.metric == "bg_ratio" else claim.metric
        assert claim.paper == paper.pair(claim.rows, metric)


def test_a_zero_shot_row_is_scored_where_its_weights_are_given(tmp_path, monkeypatch):
    """A registry entry with a predictor joins the prediction rows with its weights folder, and is
    skipped without one."""
    (tmp_path / "fake_zero_shot.py").write_text(
        "import numpy as np\n"
        "def predict(frames, folder):\n"
        "    assert (folder / 'weights.bin').exists()\n"
        "    return np.ones(frames.shape[:3], np.float32)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "weights.bin").write_bytes(b"")
    fake = comparisons.Comparison("fake", "a fake", "evaluate_priors", "priors", comparisons.PREDICTION,
                                  predictor="fake_zero_shot:predict")
    monkeypatch.setattr(comparisons, "COMPARISONS", (*comparisons.COMPARISONS, fake))
    gt = np.full((6, 8), 5.0, np.float32)
    test = [evaluate.TestFrame(gt=gt, background=None, scene="a", id="a/0")]
    frames = np.zeros((1, 6, 8, 3), np.uint8)
    scored = evaluate.evaluate_zero_shot(test, frames, {"fake": str(tmp_path / "w")}, 1e-3, 80.0)
    assert list(scored) == ["fake"] and scored["fake"]["overall"]["abs_rel"] == 0.0
    assert evaluate.evaluate_zero_shot(test, frames, {"fake": None}, 1e-3, 80.0) == {}
    sys.modules.pop("fake_zero_shot", None)


def test_only_the_stage_that_scores_zero_shot_rows_tracks_their_weights():
    """Naming a zero-shot row's weights re-runs evaluate_priors, not every row's evaluation."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    tracking = {name for name, stage in stages.items()
                if {"eval", "eval.zero_shot"} & set(stage.get("do", stage).get("params", []))}
    assert tracking == {c.stage for c in comparisons.zero_shot()} == {"evaluate_priors"}
