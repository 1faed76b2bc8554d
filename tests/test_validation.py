"""The validation pass, the choice of weights it allows, curves to watch and a row's recorded start."""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from test_train import _run, _same_weights
from uwdepth.config import HomomorphicConfig, SyntheticConfig
from uwdepth.data.cache import Cache
from uwdepth.errors import ConfigError
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.method.loop import Checkpoint, Schedule, resumable_loop
from uwdepth.method.runs import TrainingLog, describe_start
from uwdepth.method.train import train
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import build_networks


@pytest.fixture(scope="module")
def val_cache(tmp_path_factory):
    """Two rendered scenes whose val split holds three consecutive frames each (one with both neighbours)."""
    from uwdepth.data import cache, layout, sources

    root = tmp_path_factory.mktemp("val")
    sources.build_synthetic(SyntheticConfig(scenes=2, frames=12, width=96, height=60), root / "raw", progress=False)
    _, scenes = layout.load_dataset(root / "raw")
    split = layout.split_scenes(scenes, test_frames=2, val_frames=3, train_only=[])
    cache.build_cache(scenes, split, root / "cache", 64, 32, homomorphic=HomomorphicConfig(variants=0), progress=False)
    return Cache(root / "cache")


def _logged():
    rows = {}

    def log(step, metrics, depth_net):
        rows[step] = dict(metrics)
    return rows, log


def test_only_the_val_split_carries_ground_truth_into_the_cache(val_cache):
    val = val_cache.split("val")
    assert val.depth is not None and val.depth.shape == val.frames.shape[:3] and val.depth.dtype == np.float32
    assert (val.depth > 0).any()
    assert val_cache.split("train").depth is None and val_cache.split("test").depth is None


def test_the_validation_pass_changes_no_weight_and_is_logged_at_every_checkpoint(val_cache, tmp_path):
    rows, log = _logged()
    summary = train(_run(steps=4, checkpoint_every=2), val_cache, tmp_path / "on",
                    tmp_path / "ck_on", log=log, progress=False, val_metrics=depth_metrics)
    train(_run(steps=4, checkpoint_every=2, validate=False), val_cache, tmp_path / "off", tmp_path / "ck_off",
          progress=False)
    assert _same_weights(tmp_path / "on", tmp_path / "off")
    assert [s for s, r in rows.items() if "val/abs_rel" in r] == [2, 4]
    assert all({"val/loss", "val/abs_rel", "val/rmse", "val/a1"} <= rows[s].keys() for s in (2, 4))
    assert summary["val"]["abs_rel"] == pytest.approx(rows[4]["val/abs_rel"], abs=1e-6)
    assert 0 < summary["val"]["abs_rel"] < 10 and math.isfinite(summary["val"]["loss"])
    assert summary["kept"] == {"rule": "last", "step": 4}


def test_without_a_metric_the_pass_logs_the_loss_only(val_cache, tmp_path):
    rows, log = _logged()
    train(_run(steps=2, checkpoint_every=1), val_cache, tmp_path / "m", tmp_path / "ck", log=log, progress=False)
    assert "val/loss" in rows[1] and "val/abs_rel" not in rows[1]


def test_keep_best_publishes_the_weights_of_the_best_pass_and_survives_a_resume(val_cache, tmp_path):
    rows, log = _logged()
    best = _run(steps=5, checkpoint_every=1, keep="best", lr=1e-3)
    summary = train(best, val_cache, tmp_path / "best", tmp_path / "ck_best", log=log, progress=False,
                    val_metrics=depth_metrics)
    scores = {s: r["val/abs_rel"] for s, r in rows.items() if "val/abs_rel" in r}
    chosen = min(scores, key=scores.get)
    assert summary["kept"]["rule"] == "best" and summary["kept"]["step"] == chosen
    assert summary["kept"]["val_score"] == pytest.approx(scores[chosen], abs=1e-6)
    # The same run stopped at the chosen step, keeping its last weights, publishes the same numbers.
    train(_run(steps=chosen, checkpoint_every=1, keep="last", lr=1e-3), val_cache, tmp_path / "last",
          tmp_path / "ck_last", progress=False, val_metrics=depth_metrics)
    assert _same_weights(tmp_path / "best", tmp_path / "last")

    def crash(step, metrics, net):
        if step == 4:
            raise KeyboardInterrupt  # after the step-3 checkpoint, which holds the choice so far
    with pytest.raises(KeyboardInterrupt):
        train(best, val_cache, tmp_path / "resumed", tmp_path / "ck_resumed", log=crash, progress=False,
              val_metrics=depth_metrics)
    resumed = train(best, val_cache, tmp_path / "resumed", tmp_path / "ck_resumed", progress=False,
                    val_metrics=depth_metrics)
    assert resumed["resumed_from"] == 3 and resumed["kept"] == summary["kept"]
    assert _same_weights(tmp_path / "best", tmp_path / "resumed")


@pytest.fixture(scope="module")
def footage_cache(tmp_path_factory):
    """A rendered scene imported as footage (no depth), every frame kept at frame gap 2, its last
    30 % held out: the val split has no ground truth."""
    import cv2

    from uwdepth.config import FolderConfig
    from uwdepth.data import cache, layout, sources, synthetic

    root = tmp_path_factory.mktemp("footage")
    spec = synthetic.SceneSpec("dive", seed=3, frames=30, width=96, height=64, water="coastal", speed=0.08,
                               vehicle_light=False)
    (root / "frames").mkdir()
    for k, frame in enumerate(synthetic.render_scene(spec)):
        cv2.imwrite(str(root / "frames" / f"{k:03d}.png"), frame.image[..., ::-1])
    (root / "cam.yaml").write_text("width: 96\nheight: 64\nfx: 80\nfy: 80\ncx: 48\ncy: 32\n")
    sources.build_folder(FolderConfig(path=str(root / "frames"), intrinsics=str(root / "cam.yaml"), every=2),
                         root / "raw", progress=False)
    _, scenes = layout.load_dataset(root / "raw")
    split = layout.split_scenes(scenes, test_frames=2, val_frames=3, train_only=[], holdout=0.3)
    cache.build_cache(scenes, split, root / "cache", 64, 32, homomorphic=HomomorphicConfig(variants=0), progress=False)
    return Cache(root / "cache")


@pytest.mark.parametrize("keep", ["best", "last"])
def test_footage_is_scored_without_labels_against_its_start(footage_cache, tmp_path, keep):
    """Held-out frames without ground truth: the start is scored before the first step, block by block;
    keep: best may publish it; the report says, label-free, whether the published weights beat it."""
    from uwdepth.evaluation.report import label_free_check, label_free_markdown

    assert footage_cache.frame_gaps() == {"frames": 2} and footage_cache.split("val").depth is None
    summary = train(_run(steps=4, checkpoint_every=2, keep=keep, lr=1e-3), footage_cache, tmp_path / "m",
                    tmp_path / "ck", progress=False)
    start = summary["start_val"]["label_free_blocks"]
    assert len(start) >= 2 and all(math.isfinite(b) for b in start)
    check = label_free_check(summary)
    assert check is not None and check["blocks"] == len(start)
    assert check["beat_start"] == (check["ci_high"] < 0)
    if keep == "best":
        assert summary["kept"]["val_score"] <= round(summary["start_val"]["label_free"], 6)  # the start competes
        assert check["published_start"] == (summary["kept"]["step"] == 0)
    line = label_free_markdown({"full": {"runs": {"s0": summary}}}, 0.3)
    assert line.startswith("On the held-out frames (the footage's last 30%") and "- full s0 " in line


def test_keep_best_publishes_the_start_when_no_trained_pass_scores_better():
    from uwdepth.method.validation import KeptWeights

    nets = build_networks(_run(steps=1).model)
    kept = KeptWeights("best")
    start = {"loss": 0.3, "label_free": 0.10, "label_free_blocks": [0.1, 0.1]}
    kept.offer(0, start, nets.depth, nets.pose)
    kept.offer(2, {"loss": 0.2, "label_free": 0.12, "label_free_blocks": [0.12, 0.12]}, nets.depth, nets.pose)
    chosen = kept.apply(nets.depth, nets.pose, last_step=2)
    assert chosen["step"] == 0 and chosen["note"].startswith("the start") and chosen["label_free_blocks"] == [0.1, 0.1]
    assert KeptWeights.criterion(start) == "label_free"  # not the row's own loss, which differs between rows


def test_the_loop_validates_before_each_checkpoint_and_times_training_without_it(tmp_path):
    calls, logged = [], {}

    def validate(step):
        calls.append(step)
        return {"loss": 1.0 / step}

    summary = resumable_loop(lambda step: {"loss": torch.tensor(float(step))}, Schedule(5, 2, 10, frames=1),
                             Checkpoint(tmp_path / "state.pt", "x"), dict, lambda state: None,
                             log=lambda step, row: logged.update({step: row}), progress=False, validate=validate)
    assert calls == [2, 4, 5]
    assert logged[2] == {"val/loss": 0.5} and set(logged[5]) == {"loss", "frames_per_s", "val/loss"}
    assert ckpt.load_state(tmp_path / "state.pt")["val"] == {"loss": 0.2}
    assert summary["val"] == {"loss": 0.2} and "validation_seconds" in summary


def test_curves_are_mirrored_whole_to_the_watch_folder_while_a_run_logs(val_cache, tmp_path):
    run = _run(steps=3, log_every=1)
    log = TrainingLog(tmp_path / "live", run, val_cache, watch=tmp_path / "watch")
    log.start(0)
    net = build_networks(run.model).depth
    for step in (1, 2):
        log(step, {"loss": 0.5 / step, "val/abs_rel": 0.2}, net)
        mirrored = (tmp_path / "watch" / "loss.tsv").read_text()
        assert mirrored == (tmp_path / "live" / "plots" / "metrics" / "loss.tsv").read_text()
        assert mirrored.count("\n") == step + 1
    assert (tmp_path / "watch" / "val" / "abs_rel.tsv").exists()
    assert not list((tmp_path / "watch").rglob("*.tmp*"))
    log.end()


def test_ending_a_log_survives_a_seed_beside_it_removing_dvclives_step_signal(val_cache, tmp_path, monkeypatch):
    """Seeds side by side share one repository's signal file; the one that ends second finds it gone."""
    import dvclive.vscode

    run = _run(steps=1, log_every=1)
    log = TrainingLog(tmp_path / "live", run, val_cache)
    log.start(0)
    log(1, {"loss": 0.5}, build_networks(run.model).depth)
    signal = tmp_path / ".dvc" / "tmp" / "exps" / "run" / "DVCLIVE_STEP_COMPLETED"

    real_exists, real_remove = os.path.exists, os.remove

    def exists(path):  # the other seed's file is still there when this one looks...
        return True if Path(path) == signal else real_exists(path)

    def remove(path):  # ...and gone when it removes it
        if Path(path) == signal:
            raise FileNotFoundError(2, "No such file or directory", str(signal))
        return real_remove(path)

    monkeypatch.setattr(dvclive.vscode, "_find_non_queue_root", lambda: str(tmp_path))
    monkeypatch.setattr(dvclive.vscode.os.path, "exists", exists)
    monkeypatch.setattr(dvclive.vscode.os, "remove", remove)
    log.end()  # no error
    assert (tmp_path / "live" / "metrics.json").exists()  # and everything before the signal was written


def test_a_rows_summary_names_its_seeds_own_start_and_its_weights_hashes(tmp_path):
    assert describe_start(tmp_path / "none", 0) == {"from": "random initialisation"}
    folder = tmp_path / "pretrain"
    for seed, content in ((0, b"abc"), (1, b"xyz")):
        (folder / f"s{seed}").mkdir(parents=True)
        (folder / f"s{seed}" / "depth.pth").write_bytes(content)
    (folder / "INFO.json").write_text(json.dumps({"weights": True, "from": "in-air twin", "seeds": [0, 1]}))
    start = describe_start(folder, 0)
    assert start["from"] == "in-air twin" and start["folder"] == str(folder / "s0")
    assert start["sha256"] == {"depth.pth": "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"}
    assert describe_start(folder, 1)["sha256"] != start["sha256"]
    with pytest.raises(ConfigError, match="no start for seed 2"):  # never random weights without a word
        describe_start(folder, 2)
