import numpy as np
import pytest

from uwdepth.evaluation.metrics import background_error, depth_metrics, evaluation_background, mean_metrics
from uwdepth.stats import pearson


def reference_compute_errors(gt, pred):
    """Monodepth2's compute_errors, written out from its published formulas."""
    thresh = np.maximum(gt / pred, pred / gt)
    a1, a2, a3 = [(thresh < 1.25**i).mean() for i in (1, 2, 3)]
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return dict(abs_rel=abs_rel, sq_rel=sq_rel, rmse=rmse, rmse_log=rmse_log, a1=a1, a2=a2, a3=a3)


def reference_eval(gt, pred, lo, hi):
    """Monodepth2's evaluation of one image: mask, median scaling, clamp, errors."""
    mask = (gt > lo) & (gt < hi)
    g, p = gt[mask], pred[mask]
    p = p * np.median(g) / np.median(p)
    p[p < lo] = lo
    p[p > hi] = hi
    return reference_compute_errors(g, p)


@pytest.mark.parametrize("seed", range(5))
def test_depth_metrics_match_monodepth2(seed):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(0.2, 15, (24, 32))
    gt[rng.random(gt.shape) < 0.2] = 0  # pixels without ground truth
    pred = gt * rng.uniform(0.5, 1.8) * np.exp(rng.normal(0, 0.3, gt.shape)) + 0.01
    got = depth_metrics(gt, pred, 1e-3, 80)
    ref = reference_eval(gt, pred, 1e-3, 80)
    for key, value in ref.items():
        assert got[key] == pytest.approx(value, abs=1e-6), key


def test_perfect_prediction_up_to_scale():
    gt = np.random.default_rng(0).uniform(1, 10, (8, 8))
    m = depth_metrics(gt, 3.7 * gt)
    assert m["abs_rel"] == pytest.approx(0, abs=1e-12) and m["a1"] == 1.0


def test_background_error_hand_computed():
    disp = np.arange(12, dtype=np.float64).reshape(3, 4)
    mask = np.zeros((3, 4), bool)
    mask[0, :2] = True
    mask[2, 3] = True
    assert background_error(disp, mask) == pytest.approx((0 + 1 + 11) / 3)
    assert np.isnan(background_error(disp, np.zeros_like(mask)))


def test_evaluation_background_excludes_dilated_ground_truth():
    gt = np.zeros((7, 7))
    gt[3, 3] = 5.0
    bg = evaluation_background(np.ones((7, 7), bool), gt, dilation=3)
    assert not bg[2:5, 2:5].any() and bg[0, 0] and bg.sum() == 49 - 9


def test_mean_metrics_ignores_nan_and_pearson():
    assert mean_metrics([{"x": 1.0}, {"x": float("nan")}, {"x": 3.0}])["x"] == 2.0
    assert pearson([1, 2, 3], [2, 4, 6]) == pytest.approx(1.0)
    assert np.isnan(pearson([1, 1, 1], [1, 2, 3]))


def test_background_ratio_is_scale_free_and_hand_computed():
    from uwdepth.evaluation.metrics import background_ratio

    disp = np.array([[0.5, 0.5, 1.0], [2.0, 4.0, 6.0]])
    bg = np.array([[True, True, False], [False, False, False]])
    valid = ~bg
    assert background_ratio(disp, bg, valid) == pytest.approx(0.5 / 3.0)  # mean 0.5 over the median of 1, 2, 4, 6
    assert background_ratio(7.3 * disp, bg, valid) == pytest.approx(background_ratio(disp, bg, valid))
    assert np.isnan(background_ratio(disp, np.zeros_like(bg), valid))


@pytest.mark.parametrize("water", ["oceanic", "green", "turbid"])
def test_fallback_background_finds_open_water_of_any_colour(water):
    """Without mask files the open water is found from texture, whatever colour the water is
    (deep blue water has a low dark channel, which a haze rule misses)."""
    from uwdepth.data import synthetic
    from uwdepth.evaluation.evaluate import segment_background

    spec = synthetic.SceneSpec("s", seed=3, frames=24, width=192, height=120, water=water, speed=0.25,
                               vehicle_light=False)
    frames = [f for f in synthetic.render_scene(spec)][::8]
    found = [(f, segment_background(f.image, f.depth)) for f in frames if f.background.mean() > 0.05]
    assert found, "the scene shows no open water"
    for frame, guess in found:
        iou = (guess & frame.background).sum() / max((guess | frame.background).sum(), 1)
        assert iou > 0.6, iou
        assert not (guess & (frame.depth > 0)).any()  # never a pixel with ground truth


def test_a_set_without_background_says_so_in_words():
    from uwdepth.evaluation.evaluate import background_line, describe_background

    words = describe_background({"background_frames": 0, "frames": 120})
    assert "none of the 120 test frames" in words
    assert background_line({"bg_error": float("nan")}, words) == words
    assert "BGerror 1.000" in background_line({"bg_error": 1.0, "bg_ratio": 0.2}, "background in 3 of 4 test frames")


def test_average_scene_of_larger_maps_with_holes_is_not_pulled_near(tmp_path):
    """The average-scene map of ground truth larger than the test frames: a hole (depth 0) next to a
    5 m seabed must not drag the resized edge pixels below 5 m, and a pixel with depth in no frame
    takes the map's mean."""
    from uwdepth.data import layout
    from uwdepth.evaluation.evaluate import mean_training_depth

    frames = []
    for k in range(2):
        depth = np.full((40, 60), 5.0, np.float32)
        depth[:, 7 + 20 * k: 19 + 20 * k] = 0.0  # a band without ground truth, elsewhere in each frame
        depth[:8, :] = 0.0  # and a strip no frame has
        layout.write_depth(tmp_path / f"{k}.tif", depth)
        frames.append(layout.Frame("s", str(k), tmp_path / f"{k}.png", tmp_path / f"{k}.tif", None))
    scene = layout.Scene("s", tmp_path, layout.Intrinsics(60, 40, 50.0, 50.0, 30.0, 20.0), frames)
    mean = mean_training_depth([scene], ["s/0", "s/1"], (20, 30))
    assert mean.shape == (20, 30)
    assert np.allclose(mean, 5.0, atol=1e-4)
