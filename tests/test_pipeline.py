"""End to end: the real `dvc` command runs the whole pipeline on a tiny configuration."""

import json

import yaml

from conftest import make_project, run_cmd


def test_dvc_pipeline_end_to_end(tmp_path):
    work, params = make_project(tmp_path)
    dag = run_cmd(["dvc", "dag"], work)
    for stage in ("download_split", "preprocess", "pretrain", "train@full", "evaluate@full", "report"):
        assert stage in dag
    run_cmd(["dvc", "repro"], work)
    table = (work / "reports" / "ablation.md").read_text()
    for name in params["ablations"]:
        assert f"| {name} |" in table
    assert "ULAP prior" in table and "UW-Net" in table
    metrics = json.loads((work / "reports" / "metrics.json").read_text())
    assert set(metrics["rows"]) == {"start", *params["ablations"]} and {"bg_error", "bg_ratio"} <= set(metrics["rows"]["full"])
    claims = json.loads((work / "reports" / "claims.json").read_text())
    assert {c["verdict"] for c in claims} <= {"reproduced", "contradicted", "inconclusive"} and len(claims) == 10
    assert set(claims[0]) >= {"claim", "metric", "rows", "delta_mean", "ci_low", "ci_high", "verdict"}
    assert "## The paper's claims, measured" in table
    for figure in ("qualitative", "lvw", "homomorphic", "ulap_scatter", "background_masks", "frame_gap",
                   "training_curves"):
        assert (work / "reports" / "figures" / f"{figure}.png").stat().st_size > 1000
    shown = run_cmd(["dvc", "metrics", "show"], work)
    assert "reports/metrics.json" in shown and "rows.full.abs_rel" in shown and "reports/data.json" not in shown

    assert "Data and pipelines are up to date" in run_cmd(["dvc", "repro"], work)
    run_cmd(["git", "add", "-A"], work)
    run_cmd(["git", "commit", "-qm", "tiny run"], work)
    assert run_cmd(["git", "status", "--porcelain"], work) == ""

    rerun = run_cmd(["dvc", "exp", "run", "-S", "ablations.full.loss.alpha=0.05"], work)
    assert yaml.safe_load((work / "params.yaml").read_text())["ablations"]["full"]["loss"]["alpha"] == 0.05
    ran = {line.split("'")[1] for line in rerun.splitlines() if line.startswith("Running stage")}
    assert ran == {"train@full", "evaluate@full", "report"}, ran
    diff = run_cmd(["dvc", "metrics", "diff", "--all"], work)
    assert "reports/metrics.json" in diff and "rows.full.abs_rel" in diff
