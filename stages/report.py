"""Stage report: reports/results.md (every number of the run), reports/run.json (which run: commit,
machine, data), reports/ablation.{md,csv}, reports/claims.json, reports/metrics/ and the figures."""

import json
import sys
from pathlib import Path

import pandas as pd

from uwdepth import comparisons
from uwdepth.atomic import stage_outputs
from uwdepth.config import load_params
from uwdepth.data import layout
from uwdepth.errors import UwdepthError, run_cli
from uwdepth.evaluation import claims as verdicts
from uwdepth.evaluation import figures as draw
from uwdepth.evaluation import report
from uwdepth.evaluation.evaluate import read_per_frame
from uwdepth.evaluation.learning_curve import holds_for, read_choice, steps_note
from uwdepth.machine import describe_run

REPORTS = Path("reports")
PILOT = REPORTS / "pilot"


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
    scored = {name: _json(REPORTS / "eval" / f"{name}.json") for name in comparisons.reports()}
    extra = {c.name: scored[c.report] for c in comparisons.COMPARISONS
             if c.kind == comparisons.SEEDS and "mean" in scored[c.report]}
    with stage_outputs() as out:
        figures, metrics, curves = (out.dir(REPORTS / name) for name in ("figures", "metrics", "curves"))
        curve_data = draw.curve_tables(tuple(params.ablations), tuple(params.train.seeds),
                                  start_seeds=tuple(params.pretrain.seeds))
        for term, table in curve_data.items():
            table.to_csv(curves / f"{term}.tsv", sep="\t", index=False, float_format="%.6g")
        if all("skipped" in e for e in evals.values()):
            summaries = {name: _json(REPORTS / "train" / f"{name}.json") for name in params.ablations}
            text = report.without_test_markdown(summaries, params.data.folder.holdout)
            for name, content in (("ablation.md", text), ("results.md", text), ("ablation.csv", "")):
                out.write_text(REPORTS / name, content)
            out.write_json(REPORTS / "run.json", describe_run())
            out.write_json(REPORTS / "claims.json", [])
            return 0
        tables = {name: _per_frame(name) for name, e in evals.items() if "mean" in e}
        prior_frames = _per_frame("priors")
        claims, checks = verdicts.table_verdicts(tables, prior_frames[prior_frames["run"] == "average_scene"])
        rows = {name: params.ablation(name) for name in params.ablations}
        frame = report.ablation_frame({**evals, **extra}, rows, scored["priors"].get("rows"))
        out.write_json(REPORTS / "claims.json", claims)
        report.write_metrics(metrics, report.metrics_files({**evals, **extra}, claims))
        out.write_text(REPORTS / "ablation.csv", frame.to_csv(index=False, float_format="%.5g"))
        captions = draw.make_figures(draw.FigureSettings.from_params(params), {**evals, **extra}, figures)
        choice = read_choice(PILOT / "choice.json")
        steps_text, _ = steps_note(choice, params)
        if holds_for(choice, params):  # not another setting's curve
            captions["learning_curve"] = draw.learning_curve_figure(PILOT / "curves", choice, figures)
        shares = report.smoothness_markdown(draw.smoothness_shares(curve_data), rows)
        document = report.ablation_document(frame, len(params.train.seeds), claims, checks, captions,
                                            uwnet_skipped=scored["uwnet"].get("skipped"), steps_text=steps_text)
        out.write_text(REPORTS / "ablation.md", document + shares)
        trained = {name: _json(REPORTS / "train" / f"{name}.json") for name in ("pretrain", *params.ablations)
                   if (REPORTS / "train" / f"{name}.json").exists()}
        run = {**describe_run(), "compute": report.compute_used(trained), "start": trained.get("pretrain", {}).get("from")}
        out.write_json(REPORTS / "run.json", run)
        results = report.results_markdown(run, claims, checks, frame, len(params.train.seeds), steps_text=steps_text,
                                          times=report.training_times(trained))
        out.write_text(REPORTS / "results.md", results)
    print(f"report: {len(frame)} rows, {len(captions)} figures; claims {verdicts.verdict_counts(claims)}")


if __name__ == "__main__":
    sys.exit(run_cli(main))
