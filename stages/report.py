"""Stage report: reports/results.md (every number of the run), reports/run.json (which run: commit,
machine, data), reports/ablation.{md,csv}, reports/claims.json, reports/metrics/ and the figures."""

import json
import sys
from pathlib import Path

import pandas as pd

from uwdepth.atomic import stage_outputs
from uwdepth.config import Params, load_params
from uwdepth.data import layout
from uwdepth.errors import UwdepthError, run_cli
from uwdepth.evaluation import claims as verdicts
from uwdepth.evaluation import report
from uwdepth.evaluation.evaluate import read_per_frame
from uwdepth.evaluation.figures import FigureSettings, curve_tables, learning_curve_figure, make_figures, smoothness_shares
from uwdepth.evaluation.learning_curve import holds_for, read_choice, steps_note
from uwdepth.machine import describe_run

REPORTS = Path("reports")
PILOT = REPORTS / "pilot"
# Beside claim (c): LVW with its weights at mean 1 per image, which keeps the reprojection term's size
# against smoothness (the paper's LVW effect as the yardstick).
LVW_CONTROL = (verdicts.Claim("c, control", "LVW at mean-1 weights lowers AbsRel", "abs_rel", ("alpha", "lvw_control"),
                              -1, (0.186, 0.158)),
               verdicts.Claim("c, control", "LVW at mean-1 weights raises the background error (bg_ratio)", "bg_ratio",
                              ("alpha", "lvw_control"), +1, (1.396, 1.795)))


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise UwdepthError(f"{path}: missing or corrupt; run its evaluate stage first") from None


def _per_frame(name: str) -> pd.DataFrame:
    path = Path("data/eval") / name / "per_frame.csv"
    try:
        return read_per_frame(path)
    except (OSError, ValueError):
        raise UwdepthError(f"{path}: missing or corrupt; run evaluate@{name} first") from None


def main(argv=None):
    params = load_params()
    layout.set_max_pixels(params.data.max_pixels)
    evals = {name: _json(REPORTS / "eval" / f"{name}.json") for name in params.ablations}
    priors = _json(REPORTS / "eval" / "priors.json")
    uwnet = _json(REPORTS / "eval" / "uwnet.json")
    start = _json(REPORTS / "eval" / "start.json")
    extra = {name: e for name, e in (("start", start), ("uwnet", uwnet)) if "mean" in e}
    with stage_outputs() as out:
        figures, metrics, curves = (out.dir(REPORTS / name) for name in ("figures", "metrics", "curves"))
        curve_data = curve_tables(tuple(params.ablations), tuple(params.train.seeds),
                                  start_seeds=tuple(params.pretrain.seeds))
        for term, table in curve_data.items():
            table.to_csv(curves / f"{term}.tsv", sep="\t", index=False, float_format="%.6g")
        if all("skipped" in e for e in evals.values()):
            summaries = {name: _json(REPORTS / "train" / f"{name}.json") for name in params.ablations}
            checked = report.label_free_markdown(summaries, params.data.folder.holdout)
            text = (checked + "\n" if checked else "") + "No ground-truth test split: evaluation skipped.\n"
            out.write_text(REPORTS / "ablation.md", text)
            out.write_json(REPORTS / "run.json", describe_run())
            out.write_text(REPORTS / "results.md", text)
            out.write_text(REPORTS / "ablation.csv", "")
            out.write_json(REPORTS / "claims.json", [])
            return 0
        tables = {name: _per_frame(name) for name, e in evals.items() if "mean" in e}
        prior_frames = _per_frame("priors")
        average = prior_frames[prior_frames["run"] == "average_scene"]
        precondition = verdicts.evaluate_precondition({"average_scene": average, **tables}) if len(average) else []
        claims = verdicts.with_holm(verdicts.with_precondition(verdicts.evaluate_claims(tables), precondition))
        checks = verdicts.with_holm(verdicts.with_precondition(verdicts.evaluate_claims(tables, LVW_CONTROL),
                                                                  precondition)[len(precondition):])
        rows = {name: params.ablation(name) for name in params.ablations}
        frame = report.ablation_frame({**evals, **extra}, rows, priors.get("rows"))
        out.write_json(REPORTS / "claims.json", claims)
        report.write_metrics(metrics, report.metrics_files({**evals, **extra}, claims))
        out.write_text(REPORTS / "ablation.csv", frame.to_csv(index=False, float_format="%.5g"))
        captions = make_figures(figure_settings(params), {**evals, **extra}, figures)
        choice = read_choice(PILOT / "choice.json")
        steps_text, _ = steps_note(choice, params)
        if holds_for(choice, params):  # not another setting's curve
            captions["learning_curve"] = learning_curve_figure(PILOT / "curves", choice, figures)
        lvw_rows = {name for name, (loss, _) in rows.items() if loss.lvw.enabled and not loss.lvw.mean_one}
        controls = {name for name, (loss, _) in rows.items() if loss.lvw.enabled and loss.lvw.mean_one}
        shares = report.smoothness_markdown(smoothness_shares(curve_data), lvw_rows, controls)
        out.write_text(REPORTS / "ablation.md", report.ablation_document(frame, len(params.train.seeds), claims, checks,
                                                                         captions, uwnet.get("skipped"), steps_text)
                       + shares)
        trained = {name: _json(REPORTS / "train" / f"{name}.json") for name in ("pretrain", *params.ablations)
                   if (REPORTS / "train" / f"{name}.json").exists()}
        run = {**describe_run(), "compute": report.compute_used(trained), "start": trained.get("pretrain", {}).get("from")}
        out.write_json(REPORTS / "run.json", run)
        out.write_text(REPORTS / "results.md", report.results_markdown(run, claims, checks, frame,
                                                                       len(params.train.seeds), steps_text,
                                                                       report.training_times(trained)))
    counts = {v: sum(c["verdict"] == v for c in claims)
              for v in (*verdicts.PRECONDITION_VERDICTS, *verdicts.VERDICTS)}
    print(f"report: {len(frame)} rows, {len(captions)} figures; claims {counts}")


def figure_settings(params: Params) -> FigureSettings:
    return FigureSettings(seed=params.train.seeds[0], rows=tuple(params.ablations),
                          preview_frames=params.report.preview_frames, max_frame_gap=params.report.max_frame_gap,
                          bg_scenes=tuple(params.eval.bg_scenes), homomorphic=params.augment.homomorphic,
                          alpha=params.loss.alpha, lvw=params.loss.lvw,
                          reference_width=params.preprocess.reference_width)


if __name__ == "__main__":
    sys.exit(run_cli(main))
