"""Untrusted input: every malformed file or argument is one line and a non-zero exit, nothing a
command did not write is deleted, and no row name reaches a shell."""

import json
import os
import re
import resource
import struct
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
import yaml

from conftest import REPO, make_project, run_cmd, tiny_overrides
from uwdepth import textfiles
from uwdepth.config import load_params, stage_row
from uwdepth.data import layout, sources
from uwdepth.data.image_size import image_size
from uwdepth.errors import ConfigError, UwdepthError
from uwdepth.models import checkpoint as ckpt
from uwdepth.tools import cli, out_folder, predict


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
@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """A model folder as training publishes it (random weights), for `uwdepth predict --model`."""
    from uwdepth.config import ModelConfig
    from uwdepth.models.build import build_networks, model_info

    folder = tmp_path_factory.mktemp("published") / "model"
    nets = build_networks(ModelConfig())
    ckpt.save_weights(folder, nets.depth, nets.pose, model_info(ModelConfig(), 64, 96))
    return folder


# VmHWM, not ru_maxrss: Linux carries a forked child's ru_maxrss (the whole test process's) across exec
PEAK_RSS = """import sys
from uwdepth.tools.cli import entry
sys.argv[0] = "uwdepth"
try:
    entry()
finally:
    peak = [line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM:")]
    print("peak_kb", peak[0], file=sys.stderr)
"""


def _uwdepth(*args, cwd, env=None):
    """The `uwdepth` command as a user types it (its entry point; with UWDEPTH_TEST_PEAK in env, run
    so that its peak resident memory ends its stderr)."""
    env = {**os.environ, **(env or {})}
    command = [sys.executable, "-c", PEAK_RSS] if env.pop("UWDEPTH_TEST_PEAK", None) else \
        [os.path.join(os.path.dirname(sys.executable), "uwdepth")]
    return subprocess.run([*command, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300, env=env)


def _frames(folder):
    folder.mkdir()
    cv2.imwrite(str(folder / "f0.png"), np.full((64, 96, 3), 90, np.uint8))
    return folder


@pytest.mark.parametrize("out", ["nosuch/../mydata", "lnk/../nosuch/.."])
def test_an_out_with_dot_dot_is_refused_and_a_killed_rerun_deletes_nothing(tmp_path, tiny_model, out):
    """`--out nosuch/../mydata` reads as mydata to the text and as nothing to the OS; with a link on
    the way (`lnk/../nosuch/..`), the working folder itself. Refused outright, also when the publish
    fault hook would end the process right after its first rename, and on the rerun after it."""
    work = tmp_path / "work"
    (work / "mydata").mkdir(parents=True)
    (work / "mydata" / "notes.txt").write_text("mine")
    (work / "elsewhere").mkdir()
    (work / "lnk").symlink_to(work / "elsewhere")
    frames = _frames(tmp_path / "dive")
    faulty = {"UWDEPTH_PUBLISH_FAULT": "1", "UWDEPTH_PUBLISH_FAULT_ROOT": str(tmp_path)}
    for env in (faulty, {}):
        result = _uwdepth("predict", frames, "--model", tiny_model, "--out", out, cwd=work, env=env)
        assert result.returncode == 1 and "holds '..'" in result.stderr, result.stderr
    assert (work / "mydata" / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in work.iterdir()) == ["elsewhere", "lnk", "mydata"]


def test_a_folder_named_like_a_staging_folder_survives_predict(tmp_path, tiny_model):
    """`.tmp-out1~mine` holds the user's notes and no marker of ours: `predict --out out1` leaves it
    alone and says so, however often it runs, also after a run the fault hook killed right after its
    first rename (which leaves a staging folder of ours beside it, removed by the rerun)."""
    mine = tmp_path / ".tmp-out1~mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    frames = _frames(tmp_path / "dive")
    killed = _uwdepth("predict", frames, "--model", tiny_model, "--out", "out1", cwd=tmp_path,
                      env={"UWDEPTH_PUBLISH_FAULT": "1", "UWDEPTH_PUBLISH_FAULT_ROOT": str(tmp_path)})
    assert killed.returncode == -9 or killed.returncode == 137, killed.stderr
    assert len(list(tmp_path.glob(".tmp-out1~*"))) == 2  # ours and the user's
    for _ in range(2):
        result = _uwdepth("predict", frames, "--model", tiny_model, "--out", "out1", cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        assert "has no .uwdepth-staging; left alone" in result.stderr
    assert (mine / "notes.txt").read_text() == "mine" and (tmp_path / "out1" / "depth" / "f0.png").exists()
    assert list(tmp_path.glob(".tmp-out1~*")) == [mine]


def test_out_inside_an_input_and_stray_fault_variables_change_nothing(tmp_path, tiny_model):
    """`--out model/sub` would write inside the model it reads; a leaked UWDEPTH_PUBLISH_FAULT (no
    test folder named beside it) must neither kill nor stall a publish."""
    frames = _frames(tmp_path / "dive")
    result = _uwdepth("predict", frames, "--model", tiny_model, "--out", tiny_model / "sub", cwd=tmp_path)
    assert result.returncode == 1 and "lies inside the input" in result.stderr
    for stray in ({"UWDEPTH_PUBLISH_FAULT": "1"},
                  {"UWDEPTH_PUBLISH_FAULT": "1", "UWDEPTH_PUBLISH_FAULT_ROOT": str(tiny_model)}):
        result = _uwdepth("predict", frames, "--model", tiny_model, "--out", "out", cwd=tmp_path, env=stray)
        assert result.returncode == 0, result.stderr


def test_sweep_out_follows_the_marker_rules(tmp_path, monkeypatch):
    """`uwdepth sweep --out` replaces only a folder uwdepth wrote, as predict's --out does."""
    from uwdepth.tools import sweep

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sweep, "experiment_points", lambda param, row: [
        {"value": 0.1, "abs_rel": 0.2, "rmse": 1.0, "bg_error": 1.0, "bg_ratio": 0.5}])
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "alpha_sweep.md").write_text("my notes")
    for out, message in ((".", "working folder"), ("mine", "no .uwdepth-output")):
        with pytest.raises(UwdepthError, match=message):
            cli.main(["sweep", "--out", out])
    assert (tmp_path / "mine" / "alpha_sweep.md").read_text() == "my notes"
    for _ in range(2):  # a sweep folder uwdepth wrote is replaced
        assert cli.main(["sweep", "--out", "sweeps"]) == 0
    assert sorted(p.name for p in (tmp_path / "sweeps").iterdir()) == [
        ".uwdepth-output", "alpha_sweep.csv", "alpha_sweep.md", "alpha_sweep.png"]


def test_an_image_opencv_cannot_write_is_one_line(tmp_path):
    with pytest.raises(UwdepthError, match="cannot write depth map"):
        layout.write_depth(tmp_path / "depth.unknown-extension", np.zeros((4, 4), np.float32))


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
            out_folder.check_user_output(out, (str(frames / "f0.png"),))
    (tmp_path / "theirs" / out_folder.OUTPUT_MARKER).write_text("{}")  # a planted marker listing nothing
    with pytest.raises(UwdepthError, match="is not one a uwdepth command wrote"):
        out_folder.check_user_output(tmp_path / "theirs", (str(frames),))


def test_out_replaces_only_the_files_its_marker_lists(tmp_path):
    """A marker names every file written, with size and hash: a file added, or changed, since (or a
    marker copied from another output) makes the folder the user's, and it is never replaced."""
    out = tmp_path / "out"
    with out_folder.user_output(out, (), "predict") as folder:
        (folder / "depth").mkdir()
        (folder / "depth" / "f0.png").write_bytes(b"depth")
    assert out_folder.check_user_output(out) == out  # as written: a later run may replace it
    with out_folder.user_output(out, (), "predict") as folder:
        (folder / "f1.png").write_bytes(b"again")
    assert sorted(p.name for p in out.iterdir()) == [out_folder.OUTPUT_MARKER, "f1.png"]
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UwdepthError, match=r"holds .*notes.txt, which uwdepth did not write"):
        out_folder.check_user_output(out)
    (out / "notes.txt").unlink()
    (out / "f1.png").write_bytes(b"edited")
    with pytest.raises(UwdepthError, match=r"holds .*f1.png, which uwdepth did not write \(or was changed"):
        out_folder.check_user_output(out)
    copied = tmp_path / "copied"
    copied.mkdir()
    (copied / "report.pdf").write_bytes(b"mine")
    (copied / out_folder.OUTPUT_MARKER).write_bytes((out / out_folder.OUTPUT_MARKER).read_bytes())
    with pytest.raises(UwdepthError, match="report.pdf"):
        out_folder.check_user_output(copied)


def test_predict_keeps_the_onnx_model_and_the_row_it_reads(tmp_path, monkeypatch):
    """`uwdepth export --model full --out exports`, then `predict --model full --engine onnx --out
    exports`: the row's ONNX model is exports/depth.onnx, an input; so is the row's model folder."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data" / "models" / "full" / "s0").mkdir(parents=True)
    with out_folder.user_output("exports", (), "export") as folder:
        (folder / "depth.onnx").write_bytes(b"onnx")
    frames = tmp_path / "dive"
    frames.mkdir()
    cv2.imwrite(str(frames / "f0.png"), np.zeros((40, 60, 3), np.uint8))
    with pytest.raises(UwdepthError, match="holds the input exports/depth.onnx"):
        cli.main(["predict", str(frames), "--model", "full", "--engine", "onnx", "--out", "exports"])
    with pytest.raises(UwdepthError, match="holds the input data/models/full/s0"):
        cli.main(["predict", str(frames), "--model", "full", "--out", "data/models/full"])
    assert (tmp_path / "exports" / "depth.onnx").read_bytes() == b"onnx"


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


@pytest.mark.parametrize("ext", [".png", ".jpg", ".tif", ".bmp", ".ppm", ".pfm", ".webp", ".pam"])
def test_every_format_opencv_reads_here_has_its_size_read_from_its_header(tmp_path, ext):
    real = tmp_path / f"real{ext}"
    floats = ext in (".pfm", ".tif")
    image = np.zeros((30, 40) if floats else (30, 40, 3), np.float32 if floats else np.uint8)  # a depth map, or colour
    assert cv2.imwrite(str(real), image)
    disguised = tmp_path / "frame.png"  # the name says nothing: the first bytes decide
    disguised.write_bytes(real.read_bytes())
    assert image_size(disguised) == (40, 30)
    assert layout.decode_image(disguised, cv2.IMREAD_UNCHANGED, floats=floats).shape[:2] == (30, 40)


@pytest.mark.parametrize("image, message", [
    (np.zeros((30, 40, 3), np.float32), "declares 3 channels of 32-bit floats; expected one channel of floats"),
    (np.zeros((30, 40), np.float64), None),  # a float64 depth map is read
])
def test_a_depth_map_of_float_colour_is_refused_before_decoding(tmp_path, image, message):
    path = tmp_path / "depth.tif"
    cv2.imwrite(str(path), image)
    if message:
        with pytest.raises(UwdepthError, match=message):
            layout.read_depth(path)
    else:
        assert layout.read_depth(path).shape == (30, 40)


def _deflate_tiff(path, width, height, dtype, rows_per_strip=500):
    """A width x height RGBA TIFF of zeros in deflate strips: a few MB on disk, written without ever
    holding the decoded image (and in strips small enough for OpenCV to decode it whole)."""
    import zlib

    bits, sample_format = np.dtype(dtype).itemsize * 8, 3 if np.dtype(dtype).kind == "f" else 1
    strip = zlib.compress(bytes(width * rows_per_strip * 4 * bits // 8), 9)
    strips = -(-height // rows_per_strip)
    last = zlib.compress(bytes(width * (height - rows_per_strip * (strips - 1)) * 4 * bits // 8), 9)
    tags = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 4, None), (259, 3, 1, 8), (262, 3, 1, 2),
            (273, 4, strips, None), (277, 3, 1, 4), (278, 4, 1, rows_per_strip), (279, 4, strips, None),
            (284, 3, 1, 1), (338, 3, 1, 2), (339, 3, 4, None)]
    at = 8 + 2 + 12 * len(tags) + 4
    extra = {258: at, 339: at + 8, 273: at + 16, 279: at + 16 + 4 * strips}  # lists, then the strips
    data_at = at + 16 + 8 * strips
    sizes = [len(strip)] * (strips - 1) + [len(last)]
    offsets = [data_at + sum(sizes[:k]) for k in range(strips)]
    entries = b"".join(struct.pack("<HHI", t, k, n) + (struct.pack("<I", extra[t]) if v is None else
                                                        struct.pack("<HH", v, 0) if k == 3 else struct.pack("<I", v))
                       for t, k, n, v in tags)
    path.write_bytes(b"II*\x00" + struct.pack("<IH", 8, len(tags)) + entries + bytes(4)
                     + struct.pack("<4H", *[bits] * 4) + struct.pack("<4H", *[sample_format] * 4)
                     + struct.pack(f"<{strips}I", *offsets) + struct.pack(f"<{strips}I", *sizes)
                     + strip * (strips - 1) + last)


@pytest.mark.parametrize("dtype, message", [
    (np.float64, r"declares 7000x7000x4 samples of 64 bits, 1568000000 bytes decoded, more than the cap of 200000000"),
    (np.uint16, r"declares 7000x7000x4 samples of 16 bits, 392000000 bytes decoded, more than the cap of 200000000"),
])
def test_decoded_bytes_not_pixels_are_capped_in_bounded_memory(tmp_path, tiny_model, dtype, message):
    """7000x7000 RGBA is under the pixel cap, but decodes to 1.6 GB as float64 and 392 MB as 16-bit:
    refused from the header, through the command a user types, in well under 1.5 GB."""
    frames = tmp_path / "dive"
    frames.mkdir()
    _deflate_tiff(frames / "f0.tif", 7000, 7000, dtype)
    assert (frames / "f0.tif").stat().st_size < 5_000_000
    peak = {"UWDEPTH_TEST_PEAK": "1"}
    result = _uwdepth("predict", frames, "--model", tiny_model, "--out", tmp_path / "out", cwd=tmp_path, env=peak)
    assert result.returncode == 1 and "f0.tif" in result.stderr
    assert re.search(message, result.stderr), result.stderr
    peak_kb = int(result.stderr.split("peak_kb ")[-1])
    assert peak_kb < 1_500_000, peak_kb


def _png(colour: int, bits: int, transparency: bool = False, width: int = 40, height: int = 30) -> bytes:
    """A PNG of zeros of the given colour type, with a tRNS chunk before its pixels if asked."""
    import zlib

    channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}[colour]
    raw = b"".join(b"\x00" + bytes(width * channels * bits // 8) for _ in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    body = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bits, colour, 0, 0, 0))
    body += chunk(b"PLTE", bytes(12)) if colour == 3 else b""
    body += chunk(b"tRNS", bytes({3: 4, 2: 6, 0: 2}[colour])) if transparency else b""
    return body + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


@pytest.mark.parametrize("content", [
    _png(4, 16), _png(4, 8), _png(3, 8, transparency=True), _png(2, 8, transparency=True), _png(0, 16, True),
    _png(2, 8), _png(6, 16), cv2.imencode(".jpg", np.zeros((30, 40, 3), np.uint8), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1]
    .tobytes()], ids=["grey-alpha16", "grey-alpha8", "palette-trns", "rgb-trns", "grey-trns", "rgb", "rgba16",
                      "progressive-jpeg"])
def test_the_decoded_bytes_read_from_a_header_are_never_fewer_than_opencv_decodes(tmp_path, content):
    """Grey and alpha decodes to four channels, so does a tRNS chunk; a progressive JPEG holds its
    coefficients beside the image: the estimate counts what OpenCV allocates, or more."""
    from uwdepth.data.image_size import image_header

    path = tmp_path / "frame.png"
    path.write_bytes(content)
    decoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image_header(path).decoded_bytes >= decoded.nbytes


def _jpeg_after_metadata(width, height, metadata):
    app = b"".join(b"\xff\xe1" + (65535).to_bytes(2, "big") + bytes(65533) for _ in range(metadata))
    return b"\xff\xd8" + app + b"\xff\xc0\x00\x11\x08" + height.to_bytes(2, "big") + width.to_bytes(2, "big") + bytes(12)


def _tiff_with_entries_first(width, height, before, big=False):
    entry = (lambda tag, v: struct.pack("<HHQQ", tag, 16, 1, v)) if big else (
        lambda tag, v: struct.pack("<HHII", tag, 4, 1, v))
    entries = b"".join(entry(300 + k % 100, 0) for k in range(before)) + entry(256, width) + entry(257, height)
    if big:
        return b"II+\x00\x08\x00\x00\x00" + struct.pack("<Q", 16) + struct.pack("<Q", before + 2) + entries
    return b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", before + 2) + entries


DISGUISED = {  # each 12000x12000: 432 MB as RGB, 1.7 GB as float RGB, all under a few hundred KB here
    "bmp": b"BM" + bytes(12) + struct.pack("<Iii", 40, 12000, 12000) + bytes(28),
    "ppm": b"P6\n# a comment\n12000 12000\n255\n",
    "pfm": b"PF\n12000 12000\n-1.0\n",
    "pam": b"P7\nWIDTH 12000\nHEIGHT 12000\nDEPTH 3\nMAXVAL 255\nTUPLTYPE RGB\nENDHDR\n",
    "webp": b"RIFF" + struct.pack("<I", 30) + b"WEBPVP8X" + struct.pack("<I", 10) + bytes(4)
            + (11999).to_bytes(3, "little") * 2,
    "bigtiff": _tiff_with_entries_first(12000, 12000, 0, big=True),
    "jpeg after 64 KiB of metadata": _jpeg_after_metadata(12000, 12000, 2),
    "tiff with its size after entry 4096": _tiff_with_entries_first(12000, 12000, 5000),
}


@pytest.mark.parametrize("kind", DISGUISED)
def test_a_huge_image_in_any_format_named_png_is_refused_before_decoding(tmp_path, kind):
    path = tmp_path / "frame.png"
    path.write_bytes(DISGUISED[kind])
    with pytest.raises(UwdepthError, match="declares 12000x12000 pixels, more than the cap"):
        layout.read_rgb(path)
    with pytest.raises(UwdepthError, match="declares 12000x12000 pixels"):
        layout.read_depth(path)


def _tiff_300x20(after_width=(), width_kind=3):
    """An uncompressed 300x20 grey TIFF, with entries (tag, type, value) after its width's."""
    entries = [(256, width_kind, 300), *after_width, (257, 3, 20), (258, 3, 8), (259, 3, 1), (262, 3, 1),
               (273, 4, 0), (277, 3, 1), (278, 3, 20), (279, 4, 6000)]
    data_at = 8 + 2 + 12 * len(entries) + 4
    ifd = b"".join(struct.pack("<HHII", t, k, 1, data_at if t == 273 else v) for t, k, v in entries)
    return b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", len(entries)) + ifd + bytes(4) + bytes(6000)


def _jpeg_with_garbage_then_fake_frame():
    """FF 00 right after SOI, which a naive walker reads as a segment whose length lands on a 1x1
    frame header hidden in a comment after the real one; libjpeg skips FF 00 as garbage and decodes
    the real 300x200 frame."""
    real = cv2.imencode(".jpg", np.full((200, 300, 3), 128, np.uint8))[1].tobytes()
    at = 2
    while real[at + 1] != 0xC0:
        at += 2 + struct.unpack(">H", real[at + 2:at + 4])[0]
    frame_end = at + 2 + struct.unpack(">H", real[at + 2:at + 4])[0]
    fake = b"\xff\xc0\x00\x11\x08\x00\x01\x00\x01" + bytes(10)
    comment = b"\xff\xfe" + struct.pack(">H", 2 + 3 + len(fake)) + b"pad" + fake
    body = real[2:frame_end] + comment + real[frame_end:]
    fake_at = 2 + 4 + (frame_end - 2) + 4 + 3
    return b"\xff\xd8\xff\x00" + struct.pack(">H", fake_at - 4) + body


DIVERGENT = {  # headers a simple reader could read smaller than OpenCV decodes them
    "jpeg garbage then a fake frame": _jpeg_with_garbage_then_fake_frame(),
    "tiff with a second, smaller width": _tiff_300x20(after_width=[(256, 3, 3)]),  # libtiff keeps the first
    "tiff width as a signed long": _tiff_300x20(width_kind=9),
    "pgm number cut at 4096 bytes": b"P5\n#" + b"x" * (4096 - 10) + b"\n300 20\n255\n" + bytes(6000),
    "pgm comment ended by a carriage return": b"P5\n#c\r300 20\n1 1\n255\n" + bytes(6000),
    "pam lines after ENDHDR": b"P7\nWIDTH 300\nHEIGHT 20\nDEPTH 1\nMAXVAL 255\nTUPLTYPE GRAYSCALE\nENDHDR\n"
                             b"\nHEIGHT 1\n" + bytes(6000),
}


@pytest.mark.parametrize("kind", DIVERGENT)
def test_a_header_is_read_as_opencv_reads_it_or_refused(tmp_path, kind):
    path = tmp_path / "frame.png"
    path.write_bytes(DIVERGENT[kind])
    try:
        decoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        decoded = None
    ours = image_size(path)
    assert ours is None or decoded is None or ours == (decoded.shape[1], decoded.shape[0]), (ours, decoded.shape)


@pytest.mark.parametrize("content", [b"\x00\x00\x00\x0cjP  \r\n\x87\n" + bytes(40), b"\xff\x4f\xff\x51" + bytes(40),
                                     b"GIF89a" + bytes(20), b"\xff\xd8\xff\xda" + bytes(20), b"II*\x00\xff\xff\xff\x00"])
def test_an_image_whose_header_declares_no_size_is_refused(tmp_path, content):
    """JPEG 2000 (both containers), GIF, a JPEG whose scan starts before any frame header, a TIFF whose
    directory lies past its end: nothing says how large they decode, so none is decoded."""
    path = tmp_path / "frame.png"
    path.write_bytes(content)
    with pytest.raises(UwdepthError, match="has no header that declares its size"):
        layout.read_rgb(path)


class _Capture:
    """A video that declares no size and whose frames grow midway, as a stream may."""
    sizes = [(30, 40), (30, 40), (60, 80)]

    def __init__(self, path):
        self.frames = [np.zeros((*s, 3), np.uint8) for s in self.sizes]

    def isOpened(self):
        return True

    def get(self, prop):
        return 0

    def read(self):
        return (True, self.frames.pop(0)) if self.frames else (False, None)

    def release(self):
        pass


def test_a_video_is_checked_frame_by_frame(tmp_path, monkeypatch):
    video = tmp_path / "dive.mp4"
    video.write_bytes(b"x")
    monkeypatch.setattr(sources.cv2, "VideoCapture", _Capture)
    with pytest.raises(UwdepthError, match="frame 2: frame is 80x60, earlier frames are 40x30"):
        list(sources.iter_footage(video, progress=False))
    monkeypatch.setattr(_Capture, "sizes", [(6000, 6000)])
    layout.set_max_pixels(10_000_000)
    try:
        with pytest.raises(UwdepthError, match="frame 0: frame is 6000x6000 pixels, more than the cap"):
            list(sources.iter_footage(video, progress=False))
    finally:
        layout.set_max_pixels(layout.DEFAULT_MAX_PIXELS)
    monkeypatch.setattr(_Capture, "sizes", [(30, 40)] * 8)
    monkeypatch.setattr(sources, "MAX_FOOTAGE_FRAMES", 5)
    with pytest.raises(UwdepthError, match="more than 5 frames to import; set data.max_frames"):
        list(sources.iter_footage(video, progress=False))
    assert len(list(sources.iter_footage(video, max_frames=7, progress=False))) == 7


def _npy(path, descr, shape):
    header = repr({"descr": descr, "fortran_order": False, "shape": shape}).encode()
    header += b" " * (63 - (len(header) + 10) % 64) + b"\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header)
    return path


@pytest.mark.parametrize("descr, shape, message", [
    ("<f8", (200_000, 200_000), "declares 200000x200000 values, more than the cap"),
    ("|O", (4, 4), "expected a 2-D numeric depth array"),
    ("<f4", (4, 4, 4, 4), "expected a 2-D numeric depth array"),
])
def test_an_npy_header_is_read_before_the_array(tmp_path, descr, shape, message):
    path = _npy(tmp_path / "f0.npy", descr, shape)
    with pytest.raises(UwdepthError, match=message):
        layout.read_depth_array(path)
    np.save(tmp_path / "ok.npy", np.ones((3, 4), np.float32))
    assert layout.read_depth_array(tmp_path / "ok.npy").shape == (3, 4)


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
    """Every folder dep in dvc.lock counts exactly the files git tracked there when the lock was
    recorded (no __pycache__); a later commit may add a file before the next run re-records it."""
    lock = yaml.safe_load((REPO / "dvc.lock").read_text())["stages"]
    recorded = subprocess.run(["git", "log", "-1", "--format=%H", "--", "dvc.lock"], cwd=REPO, capture_output=True,
                              text=True).stdout.strip() or "HEAD"
    tracked = subprocess.run(["git", "ls-tree", "-r", "--name-only", recorded], cwd=REPO, capture_output=True,
                             text=True).stdout.split()
    for name, stage in lock.items():
        for dep in stage.get("deps", []):
            if dep["path"].startswith("src/") and "nfiles" in dep:
                files = [f for f in tracked if f.startswith(dep["path"] + "/")]
                assert dep["nfiles"] == len(files), f"{name}: {dep['path']} counts {dep['nfiles']}, git {len(files)}"


def test_every_output_named_after_a_row_waits_for_the_row_check():
    """DVC deletes a stage's outputs just before running it; a stage whose output paths hold ${key}
    must come after check_rows, through its deps, so that a name like ../../x stops the run first."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    made_by = {next(iter(o)) if isinstance(o, dict) else o: name
               for name, stage in stages.items() for o in stage.get("do", stage).get("outs", [])}

    def after_check(name, seen=()):
        deps = [d if isinstance(d, str) else next(iter(d)) for d in stages[name].get("do", stages[name]).get("deps", [])]
        return "data/rows-checked" in deps or any(
            after_check(made_by[d], (*seen, name)) for d in deps if d in made_by and made_by[d] not in seen)

    named = [n for n, st in stages.items() if any("${key}" in str(o) for o in st.get("do", st).get("outs", []))]
    assert named and all(after_check(n) for n in named), named


@pytest.mark.slow
def test_a_row_name_that_leaves_its_folder_touches_nothing_through_dvc(tmp_path):
    """`data/models/${key}` with the row ../../precious names the project's precious/ folder. DVC itself
    refuses that name here, since evaluate@<row> names the same path (one line); a name DVC accepts
    stops at check_rows, before any row's stage runs, with one line naming it."""
    work, params = make_project(tmp_path)
    run_cmd(["dvc", "repro", "pretrain"], work, timeout=1800)  # the stages before the rows, which do not track them
    (work / "precious").mkdir()
    (work / "precious" / "f").write_text("mine")
    for name, message in (("../../precious", "precious"), ("a row", "is not a valid name")):
        params["ablations"] = {"baseline": {}, name: {"loss": {"alpha": 0.1}}}
        (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        result = subprocess.run(["dvc", "repro"], cwd=work, capture_output=True, text=True, timeout=1800,
                                env={**os.environ, "DVC_NO_ANALYTICS": "1",
                                     "PATH": f"{os.path.dirname(sys.executable)}:{os.environ['PATH']}"})
        ours = [line for line in result.stderr.splitlines() if line.startswith("error:")]
        assert result.returncode != 0 and message in result.stderr and len(ours) <= 1, (name, result.stderr)
        assert "Running stage 'train@" not in result.stdout
        assert (work / "precious" / "f").read_text() == "mine"
        assert not (work / "data" / "models" / "baseline").exists()  # no row ran either


@pytest.mark.parametrize("stage", ["train", "evaluate"])
def test_dvc_repro_single_item_of_a_row_naming_a_tracked_folder_deletes_nothing(tmp_path, stage):
    """A hand-edited params.yaml row `../../docs` and `dvc repro -s 'train@../../docs'`: DVC skips the
    row check, but never deletes a path named after a row (persist), and the stage refuses the name
    in one line before it writes anything."""
    work, params = make_project(tmp_path)
    (work / "docs").mkdir()
    (work / "docs" / "results.md").write_text("the project's own page")
    run_cmd(["git", "add", "docs"], work)
    run_cmd(["git", "commit", "-qm", "docs"], work)
    params["ablations"] = {"baseline": {}, "../../docs": {"loss": {"alpha": 0.1}}}
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for dep in ("data/cache", "data/models/pretrain", "data/raw", "data/splits"):  # what DVC checks is there
        (work / dep).mkdir(parents=True)
        (work / dep / "stand-in").write_text("x")
    (work / "data" / "rows-checked").write_text("x")
    result = subprocess.run(["dvc", "repro", "-s", f"{stage}@../../docs"], cwd=work, capture_output=True, text=True,
                            timeout=600, env={**os.environ, "DVC_NO_ANALYTICS": "1",
                                              "PATH": f"{os.path.dirname(sys.executable)}:{os.environ['PATH']}"})
    assert result.returncode != 0 and sum(line.startswith("error:") for line in result.stderr.splitlines()) <= 1
    assert (work / "docs" / "results.md").read_text() == "the project's own page"
    # train@ is refused by DVC's own lookup of ablations.../../docs, evaluate@ by the stage's check
    assert ("is not a valid" if stage == "evaluate" else "are missing from 'params.yaml'") in result.stderr


def test_a_row_name_dvc_could_misread_is_refused_by_the_composition_and_the_params_check(tmp_path):
    from uwdepth.config import check_row_names
    from uwdepth.tools import exp_run

    for name in ("Full", "lvw-aug", "1row", "../../docs"):
        with pytest.raises(ConfigError, match="is not a valid"):
            load_params(_params_with(tmp_path, yaml.safe_dump({"ablations": {name: {}}})))
        with pytest.raises(ConfigError, match="is not a valid row name"):
            check_row_names({name: {}})
    composed = tmp_path / "params.yaml"
    composed.write_text(yaml.safe_dump({"ablations": {"../../docs": {}}}))
    from dvc.exceptions import DvcException

    with pytest.raises(DvcException, match="composed params.yaml: ablations entry '../../docs' is not a valid row"):
        exp_run.refuse_bad_row_names(composed)
    check_row_names({"corr_lvw": {}, "full": {}})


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
