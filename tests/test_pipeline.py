"""End to end: the real `dvc` command runs the whole pipeline on a tiny configuration."""

import json

import yaml

from conftest import PYTHON_WARNING, make_project, run_cmd
from uwdepth.evaluation.claims import PRECONDITION_VERDICTS, VERDICTS


def test_dvc_pipeline_end_to_end(tmp_path):
    work, params = make_project(tmp_path, {"pretrain": {"seeds": [0, 1]}})  # a start for a seed the rows lack
    dag = run_cmd(["dvc", "dag"], work)
    for stage in ("download_split", "preprocess", "pretrain", "train@full", "evaluate@full", "report"):
        assert stage in dag
    log = run_cmd(["dvc", "repro"], work, stderr=True)
    assert PYTHON_WARNING.findall(log) == []  # no stage prints a Python warning
    table = (work / "reports" / "ablation.md").read_text()
    for name in params["ablations"]:
        assert f"| {name} |" in table
    assert "ULAP prior" in table and "UW-Net" in table
    rows = {p.stem: json.loads(p.read_text()) for p in (work / "reports" / "metrics" / "rows").iterdir()}
    assert set(rows) == {"start", *params["ablations"]} and {"bg_error", "bg_ratio"} <= set(rows["full"])
    assert len(list((work / "reports" / "metrics" / "claims").iterdir())) == 12
    claims = json.loads((work / "reports" / "claims.json").read_text())
    assert [c["claim"][:3] for c in claims[:2]] == ["(0)", "(0)"] and len(claims) == 12
    assert {c["verdict"] for c in claims[:2]} <= set(PRECONDITION_VERDICTS)
    assert {c["verdict"] for c in claims[2:]} <= set(VERDICTS)
    assert {"scene_r"} <= set(rows["full"]) and "smoke run" not in table  # the tiny run has no pilot of its own
    assert set(claims[0]) >= {"claim", "metric", "rows", "delta_mean", "ci_low", "ci_high", "verdict", "paper_effect",
                              "detectable_effect", "per_scene"}
    assert "## The paper's claims, measured" in table and "## Smoothness's share of the training loss" in table
    for figure in ("qualitative", "lvw", "homomorphic", "ulap_scatter", "background_masks", "frame_gap",
                   "training_curves"):
        assert (work / "reports" / "figures" / f"{figure}.png").stat().st_size > 1000
    shown = run_cmd(["dvc", "metrics", "show", "--md"], work)
    assert "reports/metrics/rows/full.json" in shown and "reports/data.json" not in shown
    assert max(len(line) for line in shown.splitlines()) <= 200  # one line per row and claim, fits a screen
    plots = json.loads(run_cmd(["dvc", "plots", "show", "--json"], work))["data"]
    assert 3 <= len(plots) <= 12, sorted(plots)  # a handful: one overlay per term, and the figures
    loss = next(v for k, v in plots.items() if "loss" in k)
    runs = {point["run"] for point in loss[0]["content"]["data"]["values"]}
    assert {"pretrain/s0/in_air", "full/s0"} <= runs and len(runs) >= 3  # rows and seeds overlaid in one plot
    val = next(v for k, v in plots.items() if "validation AbsRel" in k)
    assert {point["run"] for point in val[0]["content"]["data"]["values"]} >= {"full/s0", "baseline/s0"}
    assert not (work / "reports" / "live").exists()  # the curves mirrored while training are gone once published
    summary = json.loads((work / "reports" / "train" / "full.json").read_text())
    assert summary["start"]["s0"]["from"].startswith("in-air twin") and summary["runs"]["s0"]["kept"]["rule"] == "last"
    assert summary["runs"]["s0"]["val"]["abs_rel"] > 0

    assert "Data and pipelines are up to date" in run_cmd(["dvc", "repro"], work)
    run_cmd(["git", "add", "-A"], work)
    run_cmd(["git", "commit", "-qm", "tiny run"], work)
    assert run_cmd(["git", "status", "--porcelain"], work) == ""

    rerun = run_cmd(["dvc", "exp", "run", "-S", "ablations.full.loss.alpha=0.05"], work)
    assert yaml.safe_load((work / "params.yaml").read_text())["ablations"]["full"]["loss"]["alpha"] == 0.05
    ran = {line.split("'")[1] for line in rerun.splitlines() if line.startswith("Running stage")}
    assert ran == {"check_rows", "train@full", "evaluate@full", "report"}, ran  # check_rows: the rows' names, a second
    # the rows' seeds are not the starts': one row's stage re-runs, and nothing above it (DVC runs
    # every stale stage above a target, so one row shows it as well as all seven, in a quarter of the time)
    steps = run_cmd(["dvc", "exp", "run", "train@full", "-S", "train.steps=3", "-S", "train.workers=1",
                     "-S", "train.seeds=[1]"], work)
    ran = {line.split("'")[1] for line in steps.splitlines() if line.startswith("Running stage")}
    assert ran == {"train@full"}, ran
    summary = json.loads((work / "reports" / "train" / "full.json").read_text())
    assert list(summary["start"]) == ["s1"] and summary["start"]["s1"]["folder"].endswith("pretrain/s1")
    diff = run_cmd(["dvc", "metrics", "diff", "--all"], work)
    assert "reports/metrics/rows/full.json" in diff and "abs_rel" in diff
    run = json.loads((work / "reports" / "run.json").read_text())  # which run the numbers are
    assert run["commit"] and run["cpu"] and run["torch"] and run["data_raw_md5"]
    # the device and precision each training stage resolved: the CPU here, in fp32
    assert run["compute"] == [{"device": "cpu", "card": None, "precision": "fp32"}]
    assert summary["compute"] == run["compute"][0] and summary["runs"]["s1"]["precision"] == "fp32"
    results = (work / "reports" / "results.md").read_text()
    assert results.startswith("# Results of this run") and f"`{run['commit']}`" in results and "| train@full |" in results
