"""The Depth Anything comparison row, on a tiny randomly initialised model saved with save_pretrained
(never on real weights here: its scores on the benchmark are not measured by the tests)."""

import numpy as np
import pytest
import yaml

from conftest import REPO

from uwdepth import comparisons
from uwdepth.config import parse_params
from uwdepth.errors import UwdepthError
from uwdepth.evaluation import evaluate

transformers = pytest.importorskip("transformers")


@pytest.fixture(scope="module")
def tiny_depth_anything(tmp_path_factory):
    import torch

    folder = tmp_path_factory.mktemp("depth_anything")
    backbone = transformers.Dinov2Config(hidden_size=16, num_hidden_layers=4, num_attention_heads=2,
                                         intermediate_size=32, patch_size=14, image_size=28,
                                         out_features=["stage1", "stage2", "stage3", "stage4"],
                                         reshape_hidden_states=False)
    config = transformers.DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=16,
                                              neck_hidden_sizes=[8, 8, 16, 16], fusion_hidden_size=8,
                                              head_hidden_size=8, patch_size=14)
    torch.manual_seed(0)
    transformers.DepthAnythingForDepthEstimation(config).save_pretrained(folder)
    transformers.DPTImageProcessor(size={"height": 28, "width": 28}, keep_aspect_ratio=True, ensure_multiple_of=14,
                                   image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225]
                                   ).save_pretrained(folder)
    return folder


def test_depth_anything_predicts_a_positive_disparity_at_the_frames_size(tiny_depth_anything):
    from uwdepth.models.foundation import predict_disparity

    frames = np.random.default_rng(0).integers(0, 256, (5, 24, 40, 3), dtype=np.uint8)
    disp = predict_disparity(frames, tiny_depth_anything, batch_size=2)
    assert disp.shape == (5, 24, 40) and disp.dtype == np.float32 and np.isfinite(disp).all() and (disp > 0).all()


def test_depth_anything_is_a_registered_zero_shot_row_scored_with_the_priors(tiny_depth_anything):
    entry = comparisons.BY_NAME["depth_anything"]
    assert entry in comparisons.zero_shot() and entry.stage == "evaluate_priors" and "depth_anything" in \
        comparisons.RESERVED_NAMES
    shipped = yaml.safe_load((REPO / "params.yaml").read_text())
    assert shipped["eval"]["zero_shot"] == {"depth_anything": None}  # off unless a folder is named
    shipped["eval"]["zero_shot"]["depth_anything"] = str(tiny_depth_anything)
    assert parse_params(shipped).eval.zero_shot["depth_anything"] == str(tiny_depth_anything)
    gt = np.linspace(1.0, 9.0, 24 * 40, dtype=np.float32).reshape(24, 40)
    test = [evaluate.TestFrame(id=f"a/{i}", scene="a", gt=gt, background=None) for i in range(2)]
    frames = np.random.default_rng(1).integers(0, 256, (2, 24, 40, 3), dtype=np.uint8)
    scored = evaluate.evaluate_zero_shot(test, frames, {"depth_anything": str(tiny_depth_anything)}, 1e-3, 80.0)
    assert np.isfinite(scored["depth_anything"]["overall"]["abs_rel"])


def test_a_folder_that_holds_no_model_is_one_line(tmp_path):
    from uwdepth.models.foundation import predict_disparity

    with pytest.raises(UwdepthError, match="no config.json; name a folder saved by save_pretrained"):
        predict_disparity(np.zeros((1, 8, 8, 3), np.uint8), tmp_path)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(UwdepthError, match="not a depth model transformers can load"):
        predict_disparity(np.zeros((1, 8, 8, 3), np.uint8), tmp_path)
