"""Property-based: random bytes and random params reach the readers and the validator, and the
only failures are the project's own one-line errors."""

import string

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uwdepth.config import parse_params
from uwdepth.data import layout
from uwdepth.errors import UwdepthError
from uwdepth.tools import predict

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

IMAGE_HEADERS = [b"", b"\x89PNG\r\n\x1a\n", b"II*\x00", b"MM\x00*", b"\xff\xd8\xff"]


@FAST
@given(header=st.sampled_from(IMAGE_HEADERS), body=st.binary(max_size=512), suffix=st.sampled_from([".tiff", ".png", ".jpg"]))
def test_image_reader_only_raises_clear_errors(tmp_path, header, body, suffix):
    path = tmp_path / f"frame{suffix}"
    path.write_bytes(header + body)
    try:
        rgb = layout.read_rgb(path)
    except UwdepthError as err:
        assert str(path) in str(err)
    else:
        assert rgb.ndim == 3 and rgb.shape[2] == 3


@FAST
@given(header=st.sampled_from(IMAGE_HEADERS), body=st.binary(max_size=512))
def test_depth_reader_only_raises_clear_errors(tmp_path, header, body):
    path = tmp_path / "d_SeaErra_abs_depth.tif"
    path.write_bytes(header + body)
    try:
        depth = layout.read_depth(path)
    except UwdepthError as err:
        assert str(path) in str(err)
    else:
        assert depth.ndim == 2 and (depth >= 0).all()


@FAST
@given(text=st.text(alphabet=string.printable, max_size=200))
def test_intrinsics_reader_only_raises_clear_errors(tmp_path, text):
    path = tmp_path / "cam.yaml"
    path.write_text(text)
    try:
        K = layout.read_intrinsics(path)
    except UwdepthError as err:
        assert str(path) in str(err)
    else:
        assert K.fx > 0 and K.width > 0


@FAST
@given(text=st.text(alphabet=string.printable, max_size=200))
def test_range_csv_reader_only_raises_clear_errors(tmp_path, text):
    path = tmp_path / "ranges.csv"
    path.write_text("frame,range_m,u,v\n" + text)
    try:
        predict.read_range_csv(path)
    except UwdepthError as err:
        assert str(path) in str(err)


scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=8))
keys = st.sampled_from(["data", "loss", "train", "model", "augment", "eval", "alpha", "steps", "lvw",
                        "kernel", "enabled", "source", "x"])
params_like = st.recursive(scalars, lambda children: st.one_of(st.lists(children, max_size=3),
                                                               st.dictionaries(keys, children, max_size=4)),
                           max_leaves=12)


@settings(max_examples=200, deadline=None)
@given(params=params_like)
def test_validator_only_raises_config_errors(params):
    try:
        parse_params(params)
    except UwdepthError as err:
        assert str(err).startswith("params.yaml") and "\n" not in str(err)


@settings(max_examples=100, deadline=None)
@given(section=st.sampled_from(["loss", "train", "augment", "model", "eval", "data"]), params=params_like)
def test_validator_on_sections(section, params):
    try:
        parse_params(yaml.safe_load(yaml.safe_dump({section: params})))
    except UwdepthError as err:
        assert str(err).startswith("params.yaml")


# ---------------------------------------------------------------- inputs that decode, then damaged
def _damage(blob: bytes, how: str, where: float, bits: int) -> bytes:
    """Keep, truncate at a fraction `where`, or flip `bits` bits from there on."""
    if how == "keep" or not blob:
        return blob
    cut = max(1, int(len(blob) * where))
    if how == "truncate":
        return blob[:cut]
    data = bytearray(blob)
    for k in range(bits):
        i = (cut + 7919 * k) % len(data)
        data[i] ^= 1 << (k % 8)
    return bytes(data)


DAMAGE = dict(how=st.sampled_from(["keep", "truncate", "flip"]), where=st.floats(0.0, 1.0), bits=st.integers(1, 64))


@FAST
@given(ext=st.sampled_from([".png", ".tiff", ".jpg"]), width=st.integers(1, 40), height=st.integers(1, 30),
       channels=st.sampled_from([1, 3, 4]), deep=st.booleans(), seed=st.integers(0, 2**16), **DAMAGE)
def test_real_images_damaged_decode_or_fail_clearly(tmp_path, ext, width, height, channels, deep, seed, how, where,
                                                    bits):
    import cv2
    import numpy as np

    dtype = np.uint16 if deep and ext != ".jpg" else np.uint8
    pixels = np.random.default_rng(seed).integers(0, np.iinfo(dtype).max, (height, width, channels), dtype=dtype)
    if channels == 4 and ext == ".jpg":
        pixels = pixels[..., :3]
    ok, encoded = cv2.imencode(ext, pixels.squeeze(-1) if channels == 1 else pixels)
    assert ok
    path = tmp_path / f"frame{ext}"
    path.write_bytes(_damage(encoded.tobytes(), how, where, bits))
    try:
        rgb = layout.read_rgb(path)
    except UwdepthError as err:
        assert str(path) in str(err) and "\n" not in str(err)
        assert how != "keep"  # an intact image always decodes
    else:
        assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
        if how == "keep":
            assert rgb.shape[:2] == (height, width)


@FAST
@given(width=st.integers(1, 40), height=st.integers(1, 30), special=st.sampled_from([None, "nan", "inf", "negative"]),
       other_size=st.booleans(), seed=st.integers(0, 2**16), **DAMAGE)
def test_real_depth_maps_damaged_decode_or_fail_clearly(tmp_path, width, height, special, other_size, seed, how, where,
                                                        bits):
    import cv2
    import numpy as np

    depth = np.random.default_rng(seed).uniform(0, 20, (height, width)).astype(np.float32)
    if special:
        depth.flat[seed % depth.size] = {"nan": np.nan, "inf": np.inf, "negative": -1.0}[special]
    ok, encoded = cv2.imencode(".tiff", depth)
    assert ok
    path = tmp_path / "d_SeaErra_abs_depth.tif"
    path.write_bytes(_damage(encoded.tobytes(), how, where, bits))
    expected = (height + 1, width) if other_size else (height, width)
    try:
        read = layout.read_depth(path, expected)
    except UwdepthError as err:
        assert str(path) in str(err) and "\n" not in str(err)
        if how == "keep" and not other_size:
            assert special is not None  # an intact, valid map is never refused
    else:
        assert read.shape == expected and np.isfinite(read).all() and (read >= 0).all()
        if how == "keep":
            assert special is None and not other_size and np.array_equal(read, depth)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.integers(1, 4), seed=st.integers(0, 2**16), **DAMAGE)
def test_real_videos_damaged_decode_or_fail_clearly(tmp_path, frames, seed, how, where, bits):
    import cv2
    import numpy as np

    from uwdepth.data.sources import iter_footage

    video = tmp_path / "dive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    rng = np.random.default_rng(seed)
    for _ in range(frames):
        writer.write(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    writer.release()
    video.write_bytes(_damage(video.read_bytes(), how, where, bits))
    try:
        got = list(iter_footage(video, progress=False))
    except UwdepthError as err:
        assert str(video) in str(err) and "\n" not in str(err)
        assert how != "keep"
    else:
        assert all(rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3 for _, rgb in got)
        if how == "keep":
            assert len(got) == frames


# Pieces of hostile YAML: non-UTF-8 bytes, anchors and aliases, deep nesting, huge integers,
# duplicate keys, and the params' own keys to reach the validator's branches.
HOSTILE_PIECES = [b"\xff", b"\xc3\x28", b"&a [1]", b"*a", b"[" * 80, b"{" * 80, b"9" * 400, b"-" + b"9" * 400,
                  b"loss:", b"alpha:", b"ablations:", b"full:", b"  ", b"\n", b": ", b"- ", b"1e999", b".nan",
                  b"x: 1\nx: 2\n", b"train:\n  seeds: [", b"]", b"}"]


@FAST
@given(pieces=st.lists(st.sampled_from(HOSTILE_PIECES), max_size=30))
def test_hostile_params_files_are_one_config_error_line(tmp_path, pieces):
    from uwdepth.config import load_params
    from uwdepth.errors import ConfigError

    path = tmp_path / "params.yaml"
    path.write_bytes(b"".join(pieces))
    try:
        load_params(path)
    except ConfigError as err:
        assert "\n" not in str(err) and len(str(err)) < 1000
