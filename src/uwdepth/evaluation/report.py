"""The report's tables: Table I for this data beside the paper's, the claims, and metrics for DVC."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pandas as pd

from uwdepth import comparisons, paper
from uwdepth.atomic import to_json
from uwdepth.evaluation.metrics import METRIC_KEYS

COLUMNS = list(METRIC_KEYS) + ["scene_r", "bg_error", "bg_ratio"]
LOWER_IS_BETTER = {"abs_rel", "sq_rel", "rmse", "rmse_log", "bg_error", "bg_ratio"}
HEADERS = {"abs_rel": "AbsRel", "sq_rel": "SqRel", "rmse": "RMSE", "rmse_log": "RMSElog", "a1": "d<1.25",
           "a2": "d<1.25^2", "a3": "d<1.25^3", "scene_r": "scene_r", "bg_error": "BGerror", "bg_ratio": "bg_ratio"}
HEADLINE = ("abs_rel", "rmse", "scene_r", "bg_error", "bg_ratio")  # what reports/metrics/rows/<row>.json holds

def _round(x, digits: int = 4):
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def claim_id(claim: dict) -> str:
    """A claim's short name: its letter, metric and the row it judges, e.g. ``f_rmse_full``."""
    return f"{claim['claim'][1]}_{claim['metric']}_{claim['rows'][1]}"


def metrics_files(evals: dict[str, dict], claims: list[dict]) -> dict[str, dict]:
    """The files of reports/metrics/, what `dvc metrics` and `dvc exp show` compare, one line per
    file: ``rows/<row>.json`` with a row's headline metrics (mean over seeds) and
    ``claims/<claim>.json`` with a claim's measured difference, its interval and its verdict."""
    files = {f"rows/{name}.json": {k: _round(result["mean"][k]) for k in HEADLINE}
             for name, result in evals.items() if "mean" in result}
    for c in claims:
        files[f"claims/{claim_id(c)}.json"] = {"delta": _round(c["delta_mean"]), "ci_low": _round(c["ci_low"]),
                                               "ci_high": _round(c["ci_high"]), "verdict": c["verdict"]}
    return files


def switch_sections(*sections) -> dict[str, object]:
    """Table I's switch columns of a row, by column: the config sections (at any depth of its resolved
    loss and augment sections) whose class declares a TABLE_COLUMN, each with its own table_cell()."""
    found = {}
    for section in sections:
        if hasattr(type(section), "TABLE_COLUMN"):
            found[type(section).TABLE_COLUMN] = section
        if dataclasses.is_dataclass(section):
            found.update(switch_sections(*(getattr(section, f.name) for f in dataclasses.fields(section))))
    return found


SWITCHES = paper.SWITCH_COLUMNS  # the columns the config classes declare (a test checks they are these)


def row_switches(settings: tuple | None) -> dict:
    """Table I's switch cells ("x", "" or a control's note) and alpha of one row; settings: its
    (LossConfig, AugmentConfig), or None for a row the ablations do not define (priors, UW-Net)."""
    if settings is None:
        return {**{name: "" for name in SWITCHES}, "alpha": float("nan")}
    loss, augment = settings
    sections = switch_sections(loss, augment)
    return {**{name: sections[name].table_cell() for name in SWITCHES}, "alpha": loss.alpha}


def write_metrics(folder: Path, files: dict[str, dict]) -> None:
    """Write :func:`metrics_files` into folder (a staging folder of reports/metrics)."""
    for name, content in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(to_json(content))


def ablation_frame(evals: dict[str, dict], rows: dict[str, tuple], priors: dict | None) -> pd.DataFrame:
    """Table I's layout: switches, the seven metrics, BGerror and bg_ratio (mean and std over
    seeds), the change of the mean against the baseline in percent, and the paper's numbers.
    evals: evaluated rows by name (the ablations, and each comparison row scored over seeds, such as
    "start" and "uwnet", that has a report: uwdepth.comparisons); rows: each ablation's resolved
    (LossConfig, AugmentConfig); priors: the prediction rows by name (reports/eval/priors.json's rows)."""
    table = []
    base = evals.get("baseline", {}).get("mean")
    seeded = [c for c in comparisons.COMPARISONS if c.kind == comparisons.SEEDS and c.name in evals]
    names = [*(c.name for c in seeded if c.before), *rows, *(c.name for c in seeded if not c.before)]
    for name in names:
        result = evals.get(name)
        if not result or "mean" not in result:
            continue
        entry = {"method": name, **row_switches(rows.get(name)), "seeds": len(result.get("seeds", {}))}
        for k in COLUMNS:
            entry[k] = result["mean"][k]
            entry[f"{k}_std"] = result["std"][k] if entry["seeds"] > 1 else float("nan")
            entry[f"{k}_vs_base_%"] = _change(result["mean"][k], base[k]) if base else float("nan")
        table_row = comparisons.BY_NAME[name].paper_row if name in comparisons.BY_NAME else name
        if table_row in paper.TABLE:
            for k, value in zip(paper.COLUMNS, paper.TABLE[table_row]):
                entry[f"paper_{k}"] = value
        table.append(entry)
    for name, result in (priors or {}).items():
        entry = {"method": comparisons.BY_NAME[name].label if name in comparisons.BY_NAME else name,
                 **row_switches(None), "seeds": 0}
        for k in COLUMNS:
            entry[k] = result["overall"][k]
        table.append(entry)
    return pd.DataFrame(table)


def _change(value: float, reference: float) -> float:
    if reference is None or not math.isfinite(reference) or reference == 0 or not math.isfinite(value):
        return float("nan")
    return 100.0 * (value - reference) / abs(reference)


def _fmt(x, digits=3) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def ablation_markdown(frame: pd.DataFrame, n_seeds: int) -> str:
    """This run's table (mean +- std over seeds, the best self-supervised mean per column in bold) and
    the paper's. UW-Net's BGerror is on its own scale (1 / depth in metres), so it takes no part."""
    learned = frame[frame["method"].isin(paper.SWITCHES)]  # the rows trained with the method
    best = {}
    for k in COLUMNS:
        values = learned[k].astype(float)
        if values.notna().any():
            best[k] = values.min() if k in LOWER_IS_BETTER else values.max()
    switch_head = "| method | " + " | ".join(SWITCHES) + " | alpha | "
    head = switch_head + " | ".join(HEADERS[k] for k in COLUMNS) + " |"
    rule = "|" + "---|" * (2 + len(SWITCHES) + len(COLUMNS))
    spread = " +- sample std (ddof 1) over seeds" if n_seeds > 1 else " (one seed: no spread)"
    lines = ["## This run", "", f"Test split of this data; mean over {n_seeds} seed(s){spread}. Best "
             "self-supervised mean per column in bold. scene_r: what a prediction knows beyond the mean layout, "
             "per frame the Pearson correlation of log pred and log gt once each is fitted by a line in log layout, "
             "layout = the average-scene map (0 for the layout, a constant or any power of the layout; 1 for the "
             "ground truth). bg_ratio is the scale-free background measure: "
             "mean background disparity over the median disparity of the pixels with ground truth (lower: open water "
             "predicted farther). start: the rows' start (pretrain: the fixed start train.init_from names, copied for "
             "every seed, or without one a start per seed, seed s of every row training from start s).", "",
             head, rule]
    for _, r in frame.iterrows():
        cells = [r["method"], *(r[name] for name in SWITCHES), _fmt(r["alpha"], 2)]
        for k in COLUMNS:
            text = _fmt(r[k])
            std = r.get(f"{k}_std", float("nan"))
            if text and isinstance(std, float) and math.isfinite(std):
                text += f" +- {std:.3f}"
            if r["method"] in learned["method"].values and text and math.isclose(float(r[k]), best.get(k, float("nan"))):
                text = f"**{text}**"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## The paper (FLSea, Table I)", "",
              "Change against the paper's own baseline in percent.", "",
              switch_head + " | ".join(HEADERS[k] for k in paper.COLUMNS) + " |",
              "|" + "---|" * (2 + len(SWITCHES) + len(paper.COLUMNS))]
    for name, values in paper.TABLE.items():
        on = paper.SWITCHES.get(name, ())
        alpha = paper.alpha(name)
        cells = [name, *("x" if key in on else "" for key in SWITCHES), _fmt(float("nan") if alpha is None else alpha,
                                                                             2)]
        for k, value in zip(paper.COLUMNS, values):
            text = _fmt(value)
            if name not in ("baseline", "uwnet"):
                text += f" ({_change(value, paper.value('baseline', k)):+.0f}%)"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _signed(value, digits: int = 4) -> str:
    return "" if value is None else f"{value:+.{digits}f}"


def _p_cell(claim: dict) -> str:
    """The p column: p, and Holm's adjusted p in brackets for a primary."""
    p = claim.get("p")
    if p is None or p != p:
        return ""
    return f"{p:.3f}" + (f" ({claim['p_holm']:.3f})" if claim.get("primary") else "")


def claims_markdown(claims: list[dict], checks: list[dict] = ()) -> str:
    """The verdict table: each claim's rows, the paper's effect, the measured difference with its
    run-level interval and the smallest effect the run could detect, per-scene differences, verdict
    (and the note of a run whose networks did not beat the layout)."""
    lines = ["## The paper's claims, measured", "",
             "Difference = second row minus first: per seed, the mean over test frames; then the mean over seeds. "
             "95 % interval: a t interval over the seeds (the training run is the unit; test frames of a scene "
             "are consecutive and not independent). Detectable = the interval's half-width: the smallest observed "
             "difference that would have excluded 0 (a true effect of that size shows about half the time). Paper = "
             "its Table I change relative to the first row, and that change applied to this run's first row; for the "
             "bg_ratio claims the paper's BGerror change, the only background figure it gives. *reproduced*: the interval "
             "excludes 0 on the paper's side and holds the paper's effect or lies beyond it; *reproduced, smaller than "
             "the paper's*: it excludes 0 on the paper's side and lies short of the paper's effect; *contradicted*: it "
             "excludes 0 on the other side; *smaller than the paper's*: it contains 0 but not the paper's "
             "effect; *inconclusive*: otherwise. Claim (0) *holds* where its interval excludes 0 on the baseline's "
             "side, *fails* where it does not and is *not judged* without an interval. Background claims are judged on bg_ratio: BGerror, a mean "
             "disparity, moves with a network's arbitrary global scale, so it stays in the tables but decides "
             "no verdict. p: the two-sided t test over seeds; for the registered primaries (the AbsRel claims, "
             "docs/preregistration.md) Holm's adjusted p over them in brackets, and where Holm does not reject at "
             "5 % a verdict that excludes 0 reads *inconclusive after Holm*.", "",
             "| claim | rows | paper | difference | 95 % interval | detectable | per scene | p (Holm) | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in [*claims, *checks]:
        interval = (f"[{c['ci_low']:+.4f}, {c['ci_high']:+.4f}]" if c["ci_low"] is not None else c.get("note", ""))
        paper = ("" if c.get("paper_effect") is None else
                 f"{100 * c['paper_effect']:+.0f} % ({_signed(c.get('paper_effect_here'))})")
        delta = ("" if c["delta_mean"] is None else
                 f"{c['delta_mean']:+.4f}" + (f" ({100 * c['delta_relative']:+.1f} %)" if c.get("delta_relative") else ""))
        scenes = ", ".join(f"{_signed(v, 3)}" for v in c.get("per_scene", {}).values())
        verdict = f"**{c['verdict']}**"
        if c.get("verdict_holm") not in (None, c["verdict"]):  # a primary reads as Holm leaves it
            verdict = f"**{c['verdict_holm']}** (before Holm: {c['verdict']})"
        verdict += f" ({c['caveat']})" if c.get("caveat") else ""
        p = _p_cell(c)
        lines.append(f"| {c['claim']} | {c['rows'][1]} vs {c['rows'][0]} | {paper} | {delta} | {interval} | "
                     f"{_signed(c.get('detectable_effect')).lstrip('+')} | {scenes} | {p} | {verdict} |")
    return "\n".join(lines) + "\n"


def smoothness_markdown(shares: dict[str, float], rows: dict[str, tuple]) -> str:
    """Smoothness's share of each row's training loss, and how much larger it is in the LVW rows
    (whose reprojection term is weighted while smoothness is not) than in the others; rows: each
    row's resolved (LossConfig, AugmentConfig). The LVW rows at mean-1 weights (controls) are left
    out of both sides of that ratio."""
    lvw_rows = {name for name, (loss, _) in rows.items() if loss.lvw.enabled and not loss.lvw.mean_one}
    controls = {name for name, (loss, _) in rows.items() if loss.lvw.enabled and loss.lvw.mean_one}
    if not shares:
        return ""
    lines = ["", "## Smoothness's share of the training loss", "",
             "smoothness / (reprojection + smoothness), mean over every logged step of a row's seeds.", "",
             "| row | share |", "|---|---|"]
    lines += [f"| {row} | {share:.2e} |" for row, share in shares.items()]
    weighted = [v for k, v in shares.items() if k in lvw_rows]
    plain = [v for k, v in shares.items() if k not in lvw_rows and k not in controls]
    if weighted and plain:
        ratio = (sum(weighted) / len(weighted)) / (sum(plain) / len(plain))
        lines += ["", f"LVW rows (control excluded) against the others: {ratio:.1f}x the share."]
    return "\n".join(lines) + "\n"


def precondition_markdown(claims: list[dict]) -> str:
    """The report's first lines: does the baseline beat the average-scene map (claim (0))?"""
    first = [c for c in claims if c["claim"].startswith("(0)")]
    if not first:
        return "Claim (0) was not judged: this run has no baseline row or no ground truth for the average-scene map.\n"
    lines = []
    for c in first:
        interval = "no interval" if c["ci_low"] is None else f"[{c['ci_low']:+.4f}, {c['ci_high']:+.4f}]"
        lines.append(f"- {c['claim']}: **{c['verdict']}**, difference {_signed(c['delta_mean'])} {interval}.")
    verdicts = {c["verdict"] for c in first}
    if verdicts == {"holds"}:
        lines.append("- The networks learned more than the layout: the claims below are evidence about the method.")
    elif any(c["verdict"] == "fails" and c["ci_low"] is not None and c["ci_low"] > 0 for c in first):
        lines.append("- **The networks did not beat the layout in this run**: every verdict below describes networks "
                     "that have not learned depth, and says so.")
    elif "fails" in verdicts:
        lines.append("- **Not shown**: the interval holds 0, so this run does not show that the networks learned more "
                     "than the layout; every verdict below says so.")
    else:
        lines.append("- **Not judged** (one seed gives no interval): every verdict below says so.")
    return "\n".join(lines) + "\n"


def ablation_document(frame: pd.DataFrame, n_seeds: int, claims: list[dict], checks: list[dict],
                      captions: dict[str, str], *, uwnet_skipped: str | None, steps_text: str = "") -> str:
    """reports/ablation.md: claim (0) first, how the steps were chosen, both tables, the claims and
    every figure with its caption. uwnet_skipped: why the UW-Net row was not trained (None when it was)."""
    note = ("" if uwnet_skipped is None else f"The UW-Net row was not trained in this run ({uwnet_skipped}; "
            "`dvc exp run -S uwnet.enabled=true` trains it).\n")
    text = ["# Ablation (the paper's Table I on this data)", "", "## First: does the baseline beat the average-scene map?",
            "", precondition_markdown(claims), steps_text, "", ablation_markdown(frame, n_seeds), note,
            claims_markdown(claims, checks), "## Figures", ""]
    text += [f"![{name}](figures/{name}.png)\n\n{caption}\n" for name, caption in captions.items()]
    return "\n".join(text)


def label_free_check(run: dict) -> dict | None:
    """Did a run's published weights beat its start on the held-out frames, by the label-free error?

    run: one seed's entry of reports/train/<row>.json. Compares, block by block of consecutive
    held-out targets, the published weights' error with the start's (scored before the first step).
    Returns {"start", "model", "difference", "ci_low", "ci_high", "blocks", "beat_start",
    "published_start"}, or None where the run was not scored so (its val split has ground truth)."""
    from uwdepth.evaluation.claims import run_level_interval

    start = (run.get("start_val") or {}).get("label_free_blocks")
    kept = run.get("kept") or {}
    model = kept.get("label_free_blocks") or (run.get("val") or {}).get("label_free_blocks")
    if not start or not model or len(start) != len(model):
        return None
    published_start = kept.get("rule") == "best" and kept.get("step") == 0
    if published_start:
        model = start
    difference = [m - s for m, s in zip(model, start)]
    low, high = run_level_interval(pd.Series(difference).to_numpy())
    return {"start": sum(start) / len(start), "model": sum(model) / len(model),
            "difference": sum(difference) / len(difference), "ci_low": low, "ci_high": high, "blocks": len(start),
            "beat_start": high < 0, "published_start": published_start}


def without_test_markdown(summaries: dict[str, dict], holdout: float) -> str:
    """The report of data without a ground-truth test split (own footage): the label-free lines of
    :func:`label_free_markdown`, then that evaluation was skipped."""
    checked = label_free_markdown(summaries, holdout)
    return (checked + "\n" if checked else "") + "No ground-truth test split: evaluation skipped.\n"


def label_free_markdown(summaries: dict[str, dict], holdout: float) -> str:
    """The footage report's first lines: per row and seed, whether the published weights beat the
    start on the held-out frames (the last ``holdout`` share of the footage, never trained on)."""
    lines, chose = [], False
    for row, summary in summaries.items():
        for seed, run in summary.get("runs", {}).items():
            check = label_free_check(run)
            if check is None:
                lines.append(f"- {row} {seed} was **not scored**: no held-out frame has both its sources inside "
                             "the held-out block.")
                continue
            chose = chose or (run.get("kept") or {}).get("rule") == "best"
            bounded = math.isfinite(check["ci_low"])
            interval = f"[{check['ci_low']:+.4f}, {check['ci_high']:+.4f}]" if bounded else "(one block: no interval)"
            numbers = (f"label-free error {check['model']:.4f} against the start's {check['start']:.4f}, difference "
                       f"{check['difference']:+.4f} {interval} over {check['blocks']} blocks")
            if check["published_start"]:
                verdict = "**did not beat its start: the start was published** (no trained weights scored better)"
            elif check["beat_start"]:
                verdict = "**beat its start**"
            elif check["difference"] < 0:
                verdict = ("**was not shown to beat its start** (the interval holds 0); the trained weights were "
                           "published" if bounded else "**was not shown to beat its start**; the trained weights "
                           "were published")
            else:
                verdict = "**did not beat its start** (train.keep: best publishes the start when that happens)"
            lines.append(f"- {row} {seed} {verdict}: {numbers}.")
    if not lines:
        return ""
    caveat = (" The same frames chose the published step (train.keep: best), which leans the comparison in its "
              "favour." if chose else "")
    return (f"On the held-out frames (the footage's last {holdout:.0%} or more, never trained on), scored without "
            "labels by Monodepth2's photometric error:\n\n" + "\n".join(lines) + "\n\nThe interval is a t "
            "interval over blocks of consecutive held-out frames, which share source frames at their edges: an "
            f"indication, not a test.{caveat} Against ground truth on rendered dives: reports/footage_trial.md.\n")


def training_times(summaries: dict[str, dict]) -> list[dict]:
    """Per training stage (pretrain and each row): its runs side by side, the longest run's seconds
    and the frames/s of each seed, from reports/train/<stage>.json."""
    rows = []
    for name, summary in summaries.items():
        runs = summary.get("runs") or {f"{seed} {phase}": run for phase, seeds in (summary.get("phases") or {}).items()
                                       for seed, run in seeds.items()}
        if runs:
            rows.append({"stage": "pretrain" if name == "pretrain" else f"train@{name}",
                         "runs": len(runs), "seconds": max(r.get("seconds", 0) for r in runs.values()),
                         "frames_per_s": [r.get("frames_per_s") for r in runs.values()]})
    return rows


def compute_used(summaries: dict[str, dict]) -> list[dict]:
    """The devices and precisions the training stages resolved (each summary's ``compute``), each
    once: what a run on another machine may differ in while its params read the same."""
    seen = []
    for summary in summaries.values():
        compute = summary.get("compute")
        if compute and compute not in seen:
            seen.append(compute)
    return seen


def _start_line(start: str | None) -> str:
    """Which protocol the run followed, from the pretrain stage's "from"."""
    if not start:
        return "- Start: not recorded"
    if start.endswith("(every seed)"):
        return f"- Start: {start}: the fixed start, every row and seed fine-tunes from it"
    if "in-air twin" in start:
        return f"- Start: {start}, one per seed: the robustness check, not the registered protocol"
    return f"- Start: {start}"


def registered_markdown(claims: list[dict]) -> str:
    """The registered primaries' verdicts after Holm, one line each (empty where none was judged)."""
    primaries = [c for c in claims if c.get("primary")]
    if not primaries:
        return ""
    lines = ["## The registered primary claims (AbsRel, Holm over these)", ""]
    for c in primaries:
        interval = "no interval" if c["ci_low"] is None else f"[{c['ci_low']:+.4f}, {c['ci_high']:+.4f}]"
        lines.append(f"- {c['claim']}: **{c['verdict_holm']}**, difference {_signed(c['delta_mean'])} {interval}, "
                     f"p {c['p']:.3f}, Holm {c['p_holm']:.3f}" + (f" ({c['caveat']})" if c.get("caveat") else "") + ".")
    return "\n".join(lines) + "\n\n"


def results_markdown(run: dict, claims: list[dict], checks: list[dict], frame: pd.DataFrame, n_seeds: int,
                     *, steps_text: str, times: list[dict]) -> str:
    """reports/results.md: every number of this run's results in one generated file, with the run's
    identity (commit, machine, data) first, so that a reader's own run shows where it differs."""
    gpu = f", GPU {run['gpu']}" if run.get("gpu") else ""
    lines = ["# Results of this run", "",
             "Written by the report stage (`uwdepth.evaluation.report.results_markdown`); every figure below is "
             "this run's. Compare your own run with `dvc metrics diff` (reports/metrics/).", "",
             f"- Commit: `{run.get('commit')}`", f"- Machine: {run.get('cpu')}, {run.get('cores')} cores{gpu}, "
             f"torch {run.get('torch')}", f"- Data: `data/raw` md5 `{run.get('data_raw_md5')}`",
             _start_line(run.get("start")),
             "- Registered: " + (f"[docs/preregistration.md](../docs/preregistration.md) as of commit "
                                 f"`{run['preregistration']}`" if run.get("preregistration")
                                 else "no pre-registration"),
             "- Trained on: " + ("; ".join(f"{c.get('card') or c.get('device')} in {c.get('precision')}"
                                          for c in run.get("compute") or []) or "not recorded"), "",
             "## Does the baseline beat the average-scene map?", "", precondition_markdown(claims), steps_text, "",
             registered_markdown(claims), ablation_markdown(frame, n_seeds), claims_markdown(claims, checks),
             "## Training time", "",
             "| stage | runs side by side | longest run, s | frames/s per run |", "|---|---|---|---|"]
    for t in times:
        fps = ", ".join(f"{f:.1f}" for f in t["frames_per_s"] if f is not None)
        lines.append(f"| {t['stage']} | {t['runs']} | {t['seconds']:.0f} | {fps} |")
    return "\n".join(lines) + "\n"
