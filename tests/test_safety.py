"""Untrusted input: every malformed file or argument is one line and a non-zero exit, nothing a
command did not write is deleted, and no row name reaches a shell."""

import json
import os
import resource
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
import yaml

from conftest import REPO, make_project, run_cmd, tiny_overrides
from uwdepth import atomic, textfiles
from uwdepth.config import load_params, stage_row
from uwdepth.data import layout, sources
from uwdepth.errors import ConfigError, UwdepthError
from uwdepth.models import checkpoint as ckpt
from uwdepth.tools import cli, predict


# ---------------------------------------------------------------- params and other text files
def _params_with(tmp_path, text: str):
    path = tmp_path / "params.yaml"
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


@pytest.mark.parametrize("text, message", [
    (b"loss:\n  alpha: \xff\xfe\n", r"not UTF-8 text \(line 2"),
    ("loss:\n  alpha: " + "9" * 400 + "\n", "loss.alpha = 9999.*\\.\\.\\. must be a finite number"),
    ("[" * 100_000, "nested more than 64 deep"),
    ("a: &x [1, 2]\nb: *x\n", "aliases"),
    ("ablations:\n  full: {loss: {alpha: 0.1}}\n  full: {loss: {alpha: 0.2}}\n", "duplicate key 'full'"),
    ("ablations:\n  " + "x" * 250 + ": {}\n", "is 250 characters long; names may have at most 64"),
    ("train:\n  seeds: [" + str(10**20) + "]\n", r"train.seeds\[0\] = 100000000000000000000 is out of range"),
])
def test_a_malformed_params_file_is_one_line(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message) as err:
        load_params(_params_with(tmp_path, text))
    assert "\n" not in str(err.value) and len(str(err.value)) < 400


def test_an_alias_bomb_is_refused_quickly_and_in_bounded_memory(tmp_path):
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + k)}: &{chr(98 + k)} [*{chr(97 + k)}, *{chr(97 + k)}, *{chr(97 + k)}, *{chr(97 + k)}]\n"
        for k in range(9))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ConfigError, match="aliases") as err:
        load_params(_params_with(tmp_path, bomb))
    assert len(str(err.value)) < 400
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 50_000  # KB: nothing expanded


def test_a_params_file_over_the_size_cap_is_refused_before_it_is_parsed(tmp_path):
    with pytest.raises(ConfigError, match="more than the 1048576 a params file may hold"):
        load_params(_params_with(tmp_path, "#" * (2**20 + 1)))


def test_the_params_check_of_make_repro_exits_2_with_one_line(tmp_path):
    path = _params_with(tmp_path, "a: 1\na: 2\n")
    result = subprocess.run([sys.executable, "-m", "uwdepth.config", str(path)], capture_output=True, text=True)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "duplicate key" in result.stderr


@pytest.mark.parametrize("reader, content, message", [
    (lambda p: layout.read_intrinsics(p), b"width: 10\nheight: \xc3\x28\n", "not UTF-8"),
    (lambda p: layout.read_intrinsics(p), b"width: 10\nwidth: 12\n", "duplicate key 'width'"),
    (lambda p: predict.read_range_csv(p), b"frame,range_m\nf0,\xff\n", "not UTF-8"),
    (lambda p: predict.read_range_csv(p), b"frame,range_m,u\nf0\n", "line 2: range_m, u, v and radius must be numbers"),
    (lambda p: layout.read_poses(p), b"\xfe\xff", "not UTF-8"),
])
def test_malformed_small_files_are_one_line(tmp_path, reader, content, message):
    path = tmp_path / "input"
    path.write_bytes(content)
    with pytest.raises(UwdepthError, match=message):
        reader(path)


# ---------------------------------------------------------------- row names never reach a shell
@pytest.mark.parametrize("environ, row", [({"DVC_STAGE": "train@full"}, "full"),
                                          ({"DVC_STAGE": "sub/dvc.yaml:train@lvw_aug"}, "lvw_aug")])
def test_the_row_comes_from_dvc_stage(environ, row):
    assert stage_row(None, "train", environ) == row


@pytest.mark.parametrize("environ", [{}, {"DVC_STAGE": "evaluate@full"}, {"DVC_STAGE": "train@x;touch pwned"},
                                     {"DVC_STAGE": "train@$(id)"}])
def test_a_missing_or_hostile_row_is_refused(environ):
    with pytest.raises(ConfigError):
        stage_row(None, "train", environ)


def test_no_stage_command_interpolates_a_name():
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        assert "${" not in stage.get("do", stage)["cmd"], name


# ---------------------------------------------------------------- outputs never replace the user's files
def test_out_refuses_what_it_did_not_write(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    frames = tmp_path / "dive"
    frames.mkdir()
    (frames / "f0.png").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "theirs").mkdir()
    refusals = [(".", "working folder"), ("/", "root"), ("~", "home"), (str(frames), "holds the input"),
                (str(tmp_path / "notes.txt"), "existing file"), (str(tmp_path / "theirs"), "no .uwdepth-output")]
    for out, message in refusals:
        with pytest.raises(UwdepthError, match=message):
            atomic.check_user_output(out, (str(frames / "f0.png"),))
    (tmp_path / "theirs" / atomic.OUTPUT_MARKER).write_text("{}")
    assert atomic.check_user_output(tmp_path / "theirs", (str(frames),)) == tmp_path / "theirs"


def test_predict_out_at_the_input_folder_deletes_nothing(tmp_path):
    folder = tmp_path / "dive"
    folder.mkdir()
    cv2.imwrite(str(folder / "f0.png"), np.zeros((40, 60, 3), np.uint8))
    (folder / "notes.txt").write_text("mine")
    (folder / "sub").mkdir()
    before = sorted(p.name for p in folder.rglob("*"))
    for out in (folder, folder / "f0.png"):
        with pytest.raises(UwdepthError, match="--out"):
            cli.main(["predict", str(folder), "--model", "ulap", "--out", str(out)])
    assert sorted(p.name for p in folder.rglob("*")) == before


# ---------------------------------------------------------------- bounded decoding
def test_an_image_declaring_too_many_pixels_is_refused_before_decoding(tmp_path):
    path = tmp_path / "huge.png"
    cv2.imwrite(str(path), np.zeros((6000, 6000), np.uint8))  # a few KB on disk, 108 MB decoded as RGB
    layout.set_max_pixels(10_000_000)
    try:
        with pytest.raises(UwdepthError, match="declares 6000x6000 pixels, more than the cap of 10000000"):
            layout.read_rgb(path)
    finally:
        layout.set_max_pixels(layout.DEFAULT_MAX_PIXELS)


def test_footage_links_must_stay_inside_the_folder(tmp_path):
    folder = tmp_path / "dive"
    folder.mkdir()
    outside = tmp_path / "secret.png"
    cv2.imwrite(str(outside), np.zeros((8, 8, 3), np.uint8))
    (folder / "f0.png").symlink_to(outside)
    with pytest.raises(UwdepthError, match="outside the footage folder"):
        list(sources.iter_footage(folder, progress=False))
    (folder / "f0.png").unlink()
    (folder / "a.png").symlink_to(folder / "b.png")
    (folder / "b.png").symlink_to(folder / "a.png")
    with pytest.raises(UwdepthError, match="cannot resolve"):
        list(sources.iter_footage(folder, progress=False))


# ---------------------------------------------------------------- model folders
GOOD_INFO = {"encoder": "resnet18", "decoder": "monodepth2", "model_width": 0.25, "pose_width": 0.25,
             "min_depth": 0.1, "max_depth": 100.0, "height": 64, "width": 96, "intrinsics": None}


@pytest.mark.parametrize("change, message", [
    ("{}", "lacks encoder"), ({"model_width": 40}, r"model_width must be a number in \[0.05, 2\]"),
    ({"height": 200_000, "width": 300_000}, "height must be a multiple of 32 in"), ({"width": "96"}, "width must be"),
    ({"encoder": "vgg"}, "unknown network"), ({"min_depth": 5, "max_depth": 1}, "0 < min < max"),
])
def test_a_malformed_model_description_is_one_line(tmp_path, change, message):
    info = {} if change == "{}" else {**GOOD_INFO, **change}
    (tmp_path / ckpt.MODEL_INFO).write_text(json.dumps(info))
    with pytest.raises(UwdepthError, match=message):
        ckpt.read_model_info(tmp_path)


def test_published_folders_with_bad_metadata_or_entries_are_one_line(tmp_path):
    from uwdepth.config import ModelConfig
    from uwdepth.models.build import build_networks, model_info

    nets = build_networks(ModelConfig())
    ckpt.save_weights(tmp_path, nets.depth, nets.pose, model_info(ModelConfig(), 64, 96))
    (tmp_path / ckpt.MODEL_INFO).unlink()
    encoder = torch.load(tmp_path / "encoder.pth", weights_only=True)
    torch.save({**encoder, "height": "abc"}, tmp_path / "encoder.pth")
    with pytest.raises(UwdepthError, match="height must be a multiple of 32"):
        ckpt.read_model_info(tmp_path)
    depth = torch.load(tmp_path / "depth.pth", weights_only=True)
    torch.save({**depth, next(iter(depth)): 3}, tmp_path / "depth.pth")
    torch.save(encoder, tmp_path / "encoder.pth")
    with pytest.raises(UwdepthError, match="not tensors"):
        ckpt.load_depth_model(tmp_path)


# ---------------------------------------------------------------- locks
def test_the_lock_counts_no_bytecode():
    """Every folder dep in dvc.lock counts exactly the files git tracks there (no __pycache__)."""
    lock = yaml.safe_load((REPO / "dvc.lock").read_text())["stages"]
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True).stdout.split()
    for name, stage in lock.items():
        for dep in stage.get("deps", []):
            if dep["path"].startswith("src/") and "nfiles" in dep:
                files = [f for f in tracked if f.startswith(dep["path"] + "/")]
                assert dep["nfiles"] == len(files), f"{name}: {dep['path']} counts {dep['nfiles']}, git {len(files)}"


@pytest.mark.slow
def test_hostile_row_names_run_nothing_through_dvc(tmp_path):
    """With the stages before the rows up to date (none of them tracks the rows), DVC goes straight
    to train@<row>: a name interpolated into its command would run in the shell there."""
    hostile = ["x;touch pwned", "y$(touch pwned2)", "z`touch pwned3`", "w'touch pwned4'"]
    work, params = make_project(tmp_path, profiles=True)
    run_cmd(["dvc", "repro", "pretrain"], work, timeout=1800)
    for name in hostile:
        params["ablations"] = {name: {"loss": {"alpha": 0.1}}}
        (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        run_cmd(["dvc", "repro"], work, check=False, timeout=1800)
        conf = yaml.safe_load((work / "conf" / "config.yaml").read_text())
        conf["ablations"] = {name: {}}
        (work / "conf" / "config.yaml").write_text(yaml.safe_dump(conf, sort_keys=False))
        run_cmd(["dvc", "exp", "run", *tiny_overrides()], work, check=False, timeout=1800)
        assert not list(work.rglob("pwned*")) and not list(tmp_path.glob("pwned*")), name
    assert not os.path.exists("pwned")


@pytest.mark.parametrize("content, message", [
    (b"{[1]: 2}\n", "a key must be a plain value"),
    (b"1: a\ntrue: b\n", "duplicate key"),  # one key once loaded: the second would silently win
])
def test_yaml_keys_are_plain_and_distinct(tmp_path, content, message):
    path = tmp_path / "f.yaml"
    path.write_bytes(content)
    with pytest.raises(UwdepthError, match=message):
        textfiles.load_yaml(path)


@pytest.mark.parametrize("content, message", [
    ("\ufeffframe,range_m\nf0,2.0\n", None),  # a spreadsheet's byte-order mark
    ("range_m,frame\n2.0\n", "line 2: no frame name"),
    ("frame,range_m\nf0,2.0\nf0,3.0\n", "frame f0 is logged twice"),
    ("frame,range_m\nf0,\"" + "x" * 200_000 + "\"\n", "not a readable CSV"),
])
def test_range_logs_with_odd_rows_are_one_line(tmp_path, content, message):
    path = tmp_path / "ranges.csv"
    path.write_text(content)
    if message is None:
        assert predict.read_range_csv(path) == {"f0": (2.0, None, None, 2)}
    else:
        with pytest.raises(UwdepthError, match=message):
            predict.read_range_csv(path)


def test_json_with_a_huge_integer_is_one_line(tmp_path):
    (tmp_path / "model.json").write_text('{"height": ' + "9" * 5000 + "}")
    with pytest.raises(UwdepthError, match="cannot be read"):
        textfiles.load_json(tmp_path / "model.json")


@pytest.mark.parametrize("entry, message", [
    ("[1, 2]", "needs a relative path inside the folder"),
    ("{path: /etc, intrinsics: {}}", "needs a relative path inside the folder"),
    ("{path: ../x, intrinsics: {}}", "needs a relative path inside the folder"),
    ("{path: a/a, intrinsics: {}, every: x}", "every must be a whole number"),
])
def test_a_malformed_dataset_index_is_one_line(tmp_path, entry, message):
    (tmp_path / layout.DATASET_FILE).write_text(f"source: synthetic\nscenes:\n  a: {entry}\n")
    with pytest.raises(UwdepthError, match=message):
        layout.load_dataset(tmp_path)


def test_a_null_section_in_a_row_is_refused_rather_than_reset():
    from uwdepth.config import parse_params

    with pytest.raises(ConfigError, match="ablations.r.loss.lvw must be a mapping, got None"):
        parse_params({"ablations": {"r": {"loss": {"lvw": None}}}})
