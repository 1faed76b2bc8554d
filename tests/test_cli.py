"""uwdepth predict / evaluate / export on generated footage and a tiny trained model."""

import csv
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import PYTHON_WARNING, run_cmd, write_flsea_scene
from uwdepth.config import AugmentConfig, LossConfig, ModelConfig
from uwdepth.data import layout
from uwdepth.data.cache import Cache
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.evaluation.priors import ulap_depth
from uwdepth.method.train import RunConfig, train
from uwdepth.tools import cli, predict


@pytest.fixture(scope="module")
def model_dir(tiny_cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("model")
    run = RunConfig(model=ModelConfig(width=0.25, pose_width=0.25), loss=LossConfig(automask=True), augment=AugmentConfig(),
                    steps=2, batch_size=2, device="cpu")
    train(run, Cache(tiny_cache / "cache"), out / "s0", out / "ck", progress=False)
    return out / "s0"


def _depth_by_hand(model_dir, rgb):
    """The network's depth for one frame, written out independently of the predictor: resize to the
    training size, run the depth network, map the sigmoid onto [1/max, 1/min] disparity, resize the
    disparity back (as Monodepth2 does) and invert."""
    import torch

    from uwdepth.models.checkpoint import load_depth_model

    net, info = load_depth_model(model_dir)
    small = cv2.resize(rgb, (info["width"], info["height"]), interpolation=cv2.INTER_AREA)
    with torch.no_grad():
        sigmoid = net(torch.from_numpy(small).permute(2, 0, 1)[None].float() / 255)[("disp", 0)][0, 0].numpy()
    lo, hi = 1 / info["max_depth"], 1 / info["min_depth"]
    disp = cv2.resize((lo + (hi - lo) * sigmoid).astype(np.float32), (rgb.shape[1], rgb.shape[0]),
                      interpolation=cv2.INTER_LINEAR)
    return 1.0 / disp


def _frames_folder(tmp_path, n=3, size=(80, 50)):
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for k in range(n):
        cv2.imwrite(str(folder / f"f{k:03d}.png"), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    return folder


def test_predict_folder_png_units_match_the_network(model_dir, tmp_path):
    frames = _frames_folder(tmp_path)
    out = tmp_path / "out"
    assert cli.main(["predict", str(frames), "--model", str(model_dir), "--out", str(out), "--npy",
                     "--scale", "fixed", "2.5"]) == 0
    rgb = layout.read_rgb(frames / "f001.png")
    expected_m = _depth_by_hand(model_dir, rgb) * 2.5
    png = cv2.imread(str(out / "depth" / "f001.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == rgb.shape[:2]
    assert np.abs(png / 1000.0 - expected_m).max() <= 0.0005 + 1e-6  # rounding to the millimetre
    assert np.allclose(np.load(out / "npy" / "f001.npy"), expected_m, rtol=1e-5)
    scale = json.loads((out / "scale.json").read_text())
    assert scale["mode"] == "fixed" and scale["frames"]["f002"]["scale"] == 2.5
    assert (out / "contact_sheet.png").exists() and len(list((out / "preview").iterdir())) == 3


def _video(tmp_path, frames: int):
    """A 64x32 MJPG video of random frames."""
    video = tmp_path / "dive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 32))
    for k in range(frames):
        writer.write(np.random.default_rng(k).integers(0, 255, (32, 64, 3), dtype=np.uint8))
    writer.release()
    return video


def test_predict_video_with_range_scale_and_pointcloud(model_dir, tmp_path):
    video = _video(tmp_path, 4)
    ranges = tmp_path / "ranges.csv"
    with open(ranges, "w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["frame", "range_m", "u", "v"])
        for k in range(4):
            w.writerow([f"{k:08d}", 3.0, 10, 12])
    cam = tmp_path / "cam.yaml"
    cam.write_text("width: 64\nheight: 32\nfx: 40\nfy: 40\ncx: 31.5\ncy: 15.5\n")
    out = tmp_path / "out"
    assert cli.main(["predict", str(video), "--model", str(model_dir), "--out", str(out), "--npy",
                     "--scale", "range", str(ranges), "--pointcloud", "--intrinsics", str(cam),
                     "--max-range", "1000"]) == 0
    depth = np.load(out / "npy" / "00000002.npy")
    assert np.median(depth[10:15, 8:13]) == pytest.approx(3.0, rel=1e-5)  # scaled to the reference range
    points, colours = predict.read_ply(out / "ply" / "00000002.ply")
    assert len(points) == 64 * 32
    v, u = 7, 20  # back-project one pixel by hand
    k = v * 64 + u
    z = depth[v, u]
    assert points[k] == pytest.approx([(u - 31.5) / 40 * z, (v - 15.5) / 40 * z, z], rel=1e-5)


def test_median_gt_scale(model_dir, tmp_path):
    frames = _frames_folder(tmp_path, n=1)
    gt_dir = tmp_path / "gt"
    gt_dir.mkdir()
    gt = np.full((50, 80), 4.0, np.float32)
    cv2.imwrite(str(gt_dir / "f000_SeaErra_abs_depth.tif"), gt)
    out = tmp_path / "out"
    cli.main(["predict", str(frames), "--model", str(model_dir), "--out", str(out), "--npy",
              "--scale", "median-gt", str(gt_dir)])
    assert np.median(np.load(out / "npy" / "f000.npy")) == pytest.approx(4.0, rel=1e-4)


def test_evaluate_flsea_folder_against_hand_computed_metrics(tmp_path):
    root = tmp_path / "FLSea"
    folder = write_flsea_scene(root, "tiny_canyon", frames=3, size=(121, 76))
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--model", "ulap", "--data", str(root), "--out", str(out)]) == 0
    result = json.loads((out / "metrics.json").read_text())
    rows = []
    for image in sorted((folder / "imgs").iterdir()):
        rgb = layout.read_rgb(image).astype(np.float32) / 255
        gt = layout.read_depth(folder / "depth" / f"{image.stem}_SeaErra_abs_depth.tif")
        rows.append(depth_metrics(gt, ulap_depth(rgb)))
    assert result["overall"]["abs_rel"] == pytest.approx(np.mean([r["abs_rel"] for r in rows]), rel=1e-9)
    assert result["overall"]["rmse"] == pytest.approx(np.mean([r["rmse"] for r in rows]), rel=1e-9)
    assert "| tiny_canyon |" in (out / "metrics.md").read_text()


def test_export_round_trip_and_onnx_predict(model_dir, tmp_path):
    out = tmp_path / "export"
    assert cli.main(["export", "--model", str(model_dir), "--out", str(out)]) == 0
    report = json.loads((out / "export.json").read_text())
    assert report["onnx_max_abs_diff"] < 1e-4 and report["pt2_max_abs_diff"] < 1e-4
    frames = _frames_folder(tmp_path, n=1)
    cli.main(["predict", str(frames), "--model", str(model_dir), "--out", str(tmp_path / "torch"), "--npy"])
    cli.main(["predict", str(frames), "--model", str(model_dir), "--out", str(tmp_path / "onnx"), "--npy",
              "--engine", "onnx", "--onnx", str(out / "depth.onnx")])
    a, b = (np.load(tmp_path / e / "npy" / "f000.npy") for e in ("torch", "onnx"))
    assert np.allclose(a, b, rtol=1e-3)


def test_export_and_predict_of_a_published_folder_print_no_python_warning(model_dir, tmp_path):
    command = str(Path(sys.executable).parent / "uwdepth")
    log = run_cmd([command, "export", "--model", str(model_dir), "--out", str(tmp_path / "export")], tmp_path, stderr=True)
    log += run_cmd([command, "predict", str(_frames_folder(tmp_path, n=1)), "--model", str(model_dir),
                    "--out", str(tmp_path / "depth")], tmp_path, stderr=True)
    assert PYTHON_WARNING.findall(log) == []


def test_the_warning_pattern_finds_what_python_prints():
    import subprocess

    printed = subprocess.run([sys.executable, "-c", "import warnings; warnings.warn('x', FutureWarning)"],
                             capture_output=True, text=True).stderr
    assert len(PYTHON_WARNING.findall(printed)) == 1


def test_predict_refuses_unknown_model(tmp_path):
    with pytest.raises(Exception, match="neither a model folder nor a trained ablation"):
        cli.main(["predict", str(tmp_path), "--model", "nope", "--out", str(tmp_path.parent / f"{tmp_path.name}-o")])


def test_sweep_points_from_exp_show_json(tmp_path):
    from uwdepth.tools.sweep import sweep_points, write_sweep

    def exp(alpha, abs_rel):
        return {"rev": "abc1234", "name": f"exp-{alpha}", "data": {
            "params": {"params.yaml": {"data": {"ablations": {"full": {"loss": {"alpha": alpha}}}}}},
            "metrics": {"reports/metrics/rows/full.json": {"data": {"abs_rel": abs_rel, "rmse": 2.0,
                                                                    "bg_error": 1.0, "bg_ratio": 0.5}}}}}
    shown = [{**exp(0.1, 0.2), "experiments": [{"revs": [exp(0.05, 0.25)]}, {"revs": [exp(0.3, 0.22)]}]}]
    points = sweep_points(shown, "ablations.full.loss.alpha", "full")
    assert [p["value"] for p in points] == [0.05, 0.1, 0.3]
    write_sweep(points, "ablations.full.loss.alpha", tmp_path)
    assert (tmp_path / "alpha_sweep.png").exists() and "| 0.05 | 0.25 |" in (tmp_path / "alpha_sweep.md").read_text()


def test_range_rows_match_video_frames_by_number_and_refuse_bad_radius(tmp_path):
    ranges = tmp_path / "r.csv"
    ranges.write_text("frame,range_m\n0,2.5\n1,3.0\n")
    table = predict.read_range_csv(ranges)
    assert predict.range_for_frame(table, "00000001")[0] == 3.0 and predict.range_for_frame(table, "00000007") is None
    ranges.write_text("frame,range_m,u,v,radius\n0,2.5,3,3,-2\n")
    with pytest.raises(Exception, match="line 2: radius must be a positive number of pixels"):
        predict.read_range_csv(ranges)


def test_a_refused_predict_leaves_no_output_folder(model_dir, tmp_path):
    frames = _frames_folder(tmp_path, n=3)
    ranges = tmp_path / "r.csv"
    ranges.write_text("frame,range_m\nf000,2.0\n")  # f002 lies 2 frames from the only logged range
    with pytest.raises(Exception, match=r"frame f002 is 2 frames after the last logged range \(f000\), more than"):
        cli.main(["predict", str(frames), "--model", str(model_dir), "--out", str(tmp_path / "out"),
                  "--scale", "range", str(ranges), "--max-gap", "1"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "r.csv"]


def test_a_range_log_of_every_fifth_frame_scales_every_frame(model_dir, tmp_path):
    video = _video(tmp_path, 13)
    ranges = tmp_path / "altimeter.csv"
    ranges.write_text("frame,range_m\n0,2.0\n5,3.0\n10,4.0\n")  # as a DVL log sits beside a video
    out = tmp_path / "out"
    assert cli.main(["predict", str(video), "--model", str(model_dir), "--out", str(out), "--npy",
                     "--scale", "range", str(ranges)]) == 0
    frames = json.loads((out / "scale.json").read_text())["frames"]
    assert len(frames) == 13 and len(list((out / "depth").iterdir())) == 13
    assert [frames[f"{k:08d}"]["how"] for k in (0, 1, 5, 7, 10, 12)] == \
        ["measured", "interpolated", "measured", "interpolated", "measured", "nearest"]
    assert frames["00000000"]["source"] == "range 2.0 m at the centre pixel"
    s5, s10 = frames["00000005"]["scale"], frames["00000010"]["scale"]
    assert frames["00000007"]["scale"] == pytest.approx(s5 + 0.4 * (s10 - s5))  # linear in frame position
    assert frames["00000012"]["scale"] == s10
    depth = np.load(out / "npy" / "00000005.npy")
    assert np.median(depth[14:19, 30:35]) == pytest.approx(3.0, rel=1e-5)  # the centre window at the logged range


def test_help_answers_without_loading_torch_or_opencv():
    import subprocess
    import sys

    code = ("import sys, contextlib, io\nfrom uwdepth.tools import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
            "    cli.main(['predict', '--help'])\n"
            "print(sorted(m for m in ('torch', 'cv2', 'pandas', 'matplotlib') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"
    version = subprocess.run([sys.executable, "-m", "uwdepth.tools.cli", "--version"], capture_output=True, text=True)
    assert version.stdout.strip().startswith("uwdepth ")


def test_the_cli_pixel_cap_is_the_readers_default():
    from uwdepth.tools.cli import DEFAULT_MAX_PIXELS

    assert DEFAULT_MAX_PIXELS == layout.DEFAULT_MAX_PIXELS


def test_a_row_seed_is_chosen_explicitly(tmp_path):
    for seed in (0, 1, 10):
        (tmp_path / "full" / f"s{seed}").mkdir(parents=True)
    assert predict.model_folder("full", tmp_path, seed=10) == tmp_path / "full" / "s10"
    assert predict.model_folder("full", tmp_path) == tmp_path / "full" / "s0"
    with pytest.raises(Exception, match=r"no seed 2 \(trained: 0, 1, 10\)"):
        predict.model_folder("full", tmp_path, seed=2)
