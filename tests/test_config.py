import subprocess
import sys

import pytest
import yaml

from conftest import REPO
from uwdepth.config import Params, load_params, parse_params
from uwdepth.errors import ConfigError


def test_shipped_params_are_valid():
    params = load_params(REPO / "params.yaml")
    assert isinstance(params, Params)
    assert set(params.ablations) == {"baseline", "alpha", "corr", "lvw", "aug", "lvw_aug", "corr_aug",
                                     "corr_lvw", "full"}
    assert params.ablations["baseline"].alpha == 0.15 and params.ablations["full"].alpha == 0.1


def test_ablation_overrides_only_its_columns():
    params = load_params(REPO / "params.yaml")
    loss, augment = params.ablation("lvw_aug")
    assert loss.lvw.enabled and not loss.corr.enabled and augment.homomorphic.enabled
    assert loss.lvw.kernel == params.loss.lvw.kernel and loss.smoothness == params.loss.smoothness
    with pytest.raises(ConfigError, match="no ablation named 'nope'"):
        params.ablation("nope")


@pytest.mark.parametrize("override, message", [
    ({"loss": {"alpha": 1.5}}, r"loss.alpha = 1.5 is out of range \[0.0, 1.0\]"),
    ({"loss": {"alpha": "high"}}, "loss.alpha must be a number"),
    ({"loss": {"alfa": 0.1}}, "unknown key 'alfa' in loss"),
    ({"bogus": 1}, "unknown key 'bogus' in top level"),
    ({"augment": {"homomorphic": {"cutoff_range": [-5.0, 10.0]}}}, "cutoff_range"),
    ({"augment": {"homomorphic": {"variant": "magic"}}}, "one of 'paper', 'authors'"),
    ({"loss": {"lvw": {"kernel": 24}}}, "must be odd"),
    ({"preprocess": {"width": 100}}, "multiple of 32"),
    ({"train": {"steps": 2.5}}, "train.steps must be an integer"),
    ({"train": {"frame_ids": [1, 0]}}, "frame_ids must start with 0"),
    ({"ablations": {}}, "at least one"),
    ({"ablations": {"x": {"lvw": "yes"}}}, "ablations.x.lvw must be true or false"),
    ({"data": {"source": "ftp"}}, "data.source must be one of"),
    ({"eval": {"test_frames": 0}}, "eval.test_frames = 0 is out of range"),
    ({"train": {"seeds": []}}, "seeds must list at least one"),
])
def test_invalid_params_are_refused(override, message):
    with pytest.raises(ConfigError, match=message):
        parse_params(override)


def test_stage_exits_2_with_one_line_and_writes_nothing(tmp_path):
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({"loss": {"alpha": 2.0}}))
    result = subprocess.run([sys.executable, str(REPO / "stages" / "download_split.py")], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip() == "error: params.yaml: loss.alpha = 2.0 is out of range [0.0, 1.0]"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]


def test_broken_yaml_is_one_line(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("loss: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params(path)
