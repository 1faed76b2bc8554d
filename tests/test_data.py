import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import REPO, write_flsea_scene
from uwdepth.config import AugmentConfig, FlseaConfig, FolderConfig
from uwdepth.data import layout, sources, synthetic
from uwdepth.errors import UwdepthError


def _scenes(root, names=("flatiron", "horse_canyon", "tiny_canyon", "u_canyon")):
    raw = root.parent / "raw"
    raw.mkdir()
    sources.build_flsea(FlseaConfig(root=str(root), scenes=list(names)), raw, root.parent / "dl")
    return layout.load_dataset(raw)[1]


def test_split_rule_per_scene(flsea_root):
    scenes = _scenes(flsea_root)
    split = layout.split_scenes(scenes, test_frames=4, val_frames=2, train_only=["horse_canyon"])
    for scene in scenes:
        ids = [f.id for f in scene.frames]
        if scene.name == "horse_canyon":
            assert all(i in split["train"] for i in ids)
            continue
        assert [i for i in split["test"] if i.startswith(scene.name + "/")] == ids[-4:]
        assert [i for i in split["val"] if i.startswith(scene.name + "/")] == ids[-6:-4]
        assert [i for i in split["train"] if i.startswith(scene.name + "/")] == ids[:-6]
    assert len(split["train"]) == 12 + 3 * 6 and len(split["test"]) == 12


def test_training_neighbours_stay_in_scene_and_split(flsea_root):
    scenes = _scenes(flsea_root)
    split = layout.split_scenes(scenes, test_frames=4, val_frames=2, train_only=["horse_canyon"])
    train = split["train"]
    samples = layout.training_targets(train, [-1, 1])
    for target, *neighbours in samples:
        scene = train[target].split("/")[0]
        assert all(train[j].split("/")[0] == scene for j in neighbours)
    # each scene loses its first and last training frame as a target
    assert len(samples) == len(train) - 2 * 4


def test_split_refuses_too_few_frames(flsea_root):
    scenes = _scenes(flsea_root)
    with pytest.raises(UwdepthError, match="flatiron: has 12 frames, the split needs at least 15"):
        layout.split_scenes(scenes, test_frames=10, val_frames=2, train_only=[])


def test_flsea_reader_layout_and_intrinsics(flsea_root):
    scenes = _scenes(flsea_root)
    assert [s.name for s in scenes] == ["flatiron", "horse_canyon", "tiny_canyon", "u_canyon"]
    scene = scenes[0]
    assert len(scene.frames) == 12 and scene.has_depth
    assert scene.frames[0].depth.name.endswith("_SeaErra_abs_depth.tif")
    assert (flsea_root.parent / "raw" / "canyons" / "flatiron").is_symlink()  # never copied


def test_flsea_intrinsics_scaled_to_frame_size(tmp_path):
    root = tmp_path / "FLSea"
    write_flsea_scene(root, "tiny_canyon", frames=6, size=(121, 76))
    raw = tmp_path / "raw"
    raw.mkdir()
    sources.build_flsea(FlseaConfig(root=str(root), scenes=["tiny_canyon"]), raw, tmp_path / "dl")
    (scene,) = layout.load_dataset(raw)[1]
    assert scene.intrinsics.width == 121
    assert scene.intrinsics.fx == pytest.approx(1175.3913 * 121 / 968)
    assert scene.intrinsics.cy == pytest.approx(271.2117 * 76 / 608)


def test_flsea_mask_files_are_not_frames(tmp_path):
    root = tmp_path / "FLSea"
    folder = write_flsea_scene(root, "tiny_canyon", frames=5, size=(121, 76))
    stem = sorted((folder / "imgs").iterdir())[0].stem
    cv2.imwrite(str(folder / "imgs" / f"{stem}_skyMask.png"), np.zeros((76, 121), np.uint8))
    scene = layout.scan_scene("tiny_canyon", folder, layout.FLSEA_CANYONS_INTRINSICS, require_depth=True)
    assert len(scene.frames) == 5
    assert scene.frames[0].mask.name == f"{stem}_skyMask.png"


@pytest.mark.parametrize("fault, message", [
    ("missing_dir", "missing"),
    ("empty_scene", "has no frames"),
    ("unpaired_image", "no depth map"),
    ("unpaired_depth", "depth map without an image"),
])
def test_scene_faults(tmp_path, fault, message):
    root = tmp_path / "FLSea"
    folder = write_flsea_scene(root, "u_canyon", frames=4)
    images = sorted((folder / "imgs").iterdir())
    if fault == "missing_dir":
        folder = folder.parent / "elsewhere"
    elif fault == "empty_scene":
        for p in images:
            p.unlink()
    elif fault == "unpaired_image":
        next((folder / "depth").iterdir()).unlink()
    elif fault == "unpaired_depth":
        images[0].unlink()
    with pytest.raises(UwdepthError, match=message):
        layout.scan_scene("u_canyon", folder, layout.FLSEA_CANYONS_INTRINSICS, require_depth=True)


def test_image_readers_refuse_bad_files(tmp_path):
    truncated = tmp_path / "t.tiff"
    good = cv2.imencode(".tiff", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    truncated.write_bytes(good[: len(good) // 3])
    empty = tmp_path / "e.tiff"
    empty.write_bytes(b"")
    with pytest.raises(UwdepthError, match="t.tiff: cannot decode image"):
        layout.read_rgb(truncated)
    with pytest.raises(UwdepthError, match="e.tiff: image is an empty file"):
        layout.read_rgb(empty)
    with pytest.raises(UwdepthError, match="not found"):
        layout.read_rgb(tmp_path / "missing.tiff")


def test_image_reader_converts_gray_and_16bit(tmp_path):
    cv2.imwrite(str(tmp_path / "g.png"), np.full((4, 5), 200, np.uint8))
    cv2.imwrite(str(tmp_path / "w.png"), np.full((4, 5, 3), 65535, np.uint16))
    assert layout.read_rgb(tmp_path / "g.png").shape == (4, 5, 3)
    assert layout.read_rgb(tmp_path / "w.png").dtype == np.uint8
    assert layout.read_rgb(tmp_path / "w.png").max() == 255


@pytest.mark.parametrize("values, shape, message", [
    (np.full((4, 5), np.nan, np.float32), (4, 5), "NaN or inf"),
    (np.full((4, 5), np.inf, np.float32), (4, 5), "NaN or inf"),
    (np.full((4, 5), -1.0, np.float32), (4, 5), "negative"),
    (np.ones((4, 5), np.float32), (8, 5), "depth map is 5x4, its image is 5x8"),
    (np.ones((4, 5), np.uint8), (4, 5), "expected a single-channel float32"),
])
def test_depth_reader_refuses(tmp_path, values, shape, message):
    path = tmp_path / "d.tif"
    cv2.imwrite(str(path), values)
    with pytest.raises(UwdepthError, match=message):
        layout.read_depth(path, shape)


@pytest.mark.parametrize("content, message", [
    ({"width": 10, "height": 8, "fx": -1, "fy": 1, "cx": 1, "cy": 1}, "positive"),
    ({"width": 10, "height": 8, "K": [[1, 0], [0, 1]]}, "K must be 3x3"),
    ({"width": 10, "height": 8, "fx": 1}, "lack 'fy'"),
    ([1, 2, 3], "must be a mapping"),
])
def test_intrinsics_refused(content, message):
    with pytest.raises(UwdepthError, match=message):
        layout.intrinsics_from_dict(content, "cam.yaml")


def _grey_video(folder: Path) -> Path:
    """folder/dive.avi: six flat 64x40 frames growing brighter, and folder/cam.yaml for a 640x400 camera."""
    video = folder / "dive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 40))
    for k in range(6):
        writer.write(np.full((40, 64, 3), 20 * k, np.uint8))
    writer.release()
    (folder / "cam.yaml").write_text("width: 640\nheight: 400\nfx: 500\nfy: 500\ncx: 320\ncy: 200\n")
    return video


def test_folder_source_from_video(tmp_path):
    video = _grey_video(tmp_path)
    raw = tmp_path / "raw"
    raw.mkdir()
    sources.build_folder(FolderConfig(path=str(video), intrinsics=str(tmp_path / "cam.yaml"), every=2), raw)
    source, (scene,) = layout.load_dataset(raw)
    assert source == "folder" and len(scene.frames) == 6 and scene.frame_gap == 2 and not scene.has_depth
    assert scene.intrinsics.fx == pytest.approx(50.0)
    split = layout.split_scenes([scene], test_frames=2, val_frames=1, train_only=[])
    assert split["test"] == [] and split["val"] == [] and len(split["train"]) == 6
    held = layout.split_scenes([scene], test_frames=2, val_frames=1, train_only=[], holdout=0.3)
    # 30 % is 2 frames, short of a useful check at gap 2: the block grows, to at most half the scene
    assert held["train"] == [f.id for f in scene.frames[:3]] and held["val"] == [f.id for f in scene.frames[3:]]
    assert layout._held_out(240, 0.1, 3) == 24 and layout._held_out(240, 0.1, 12) == 34
    # the gap multiplies the sources' offsets: frame t learns from t-2 and t+2
    assert layout.training_targets(held["train"], [-1, 1], {"dive": 2}) == []
    assert layout.training_targets(split["train"], [-1, 1], {"dive": 2}) == [(2, 0, 4), (3, 1, 5)]


def test_folder_source_with_auto_gap_measures_the_motion_and_keeps_every_frame(tmp_path):
    spec = synthetic.SceneSpec("slow", seed=5, frames=16, width=96, height=64, water="coastal", speed=0.04,
                               vehicle_light=False)
    video = tmp_path / "slow.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    for frame in synthetic.render_scene(spec):
        writer.write(np.ascontiguousarray(frame.image[..., ::-1]))
    writer.release()
    (tmp_path / "cam.yaml").write_text("width: 96\nheight: 64\nfx: 80\nfy: 80\ncx: 48\ncy: 32\n")
    raw = tmp_path / "raw"
    raw.mkdir()
    motion = sources.build_folder(FolderConfig(path=str(video), intrinsics=str(tmp_path / "cam.yaml"), every="auto"),
                                  raw, progress=False, train_size=(96, 64), target_px=3.0)
    measured = motion["slow"]
    assert measured["flow_px_by_step"]["1"] < 3.0 < measured["flow_px_by_step"][str(len(measured["flow_px_by_step"]))]
    assert measured["chosen"] > 1
    _, (scene,) = layout.load_dataset(raw)
    assert len(scene.frames) == 16 and scene.frame_gap == measured["chosen"]


def test_folder_source_refuses_undecodable_video(tmp_path):
    video = tmp_path / "broken.mp4"
    video.write_bytes(b"\x00not a video at all" * 10)
    (tmp_path / "cam.yaml").write_text("width: 64\nheight: 40\nfx: 50\nfy: 50\ncx: 32\ncy: 20\n")
    raw = tmp_path / "raw"
    raw.mkdir()
    with pytest.raises(UwdepthError, match="broken.mp4: (cannot open video|video has no decodable frames)"):
        sources.build_folder(FolderConfig(path=str(video), intrinsics=str(tmp_path / "cam.yaml")), raw)


def _run_stage(workdir: Path, stage: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "stages" / f"{stage}.py")], cwd=workdir,
                          capture_output=True, text=True, timeout=300)


def test_stage_refuses_bad_flsea_root_and_keeps_outputs(tmp_path):
    (tmp_path / "params.yaml").write_text(f"data:\n  source: flsea\n  flsea:\n    root: {tmp_path / 'nowhere'}\n"
                                          "ablations:\n  full: {}\n")
    (tmp_path / "data" / "raw").mkdir(parents=True)
    (tmp_path / "data" / "raw" / "keep.txt").write_text("previous output")
    result = _run_stage(tmp_path, "download_split")
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().count("\n") == 0 and "nowhere: no canyons/ folder" in result.stderr
    assert (tmp_path / "data" / "raw" / "keep.txt").read_text() == "previous output"
    assert not list((tmp_path / "data").glob(".tmp-*"))


def test_stage_splits_flsea_root(tmp_path):
    root = tmp_path / "FLSea"
    for scene in ("tiny_canyon", "horse_canyon"):
        write_flsea_scene(root, scene, frames=10, size=(121, 76))
    (tmp_path / "params.yaml").write_text(
        "data:\n  source: flsea\n  val_frames: 2\n  train_only_scenes: [horse_canyon]\n"
        f"  flsea:\n    root: {root}\n    scenes: [horse_canyon, tiny_canyon]\neval:\n  test_frames: 3\n"
        "ablations:\n  full: {}\n")
    result = _run_stage(tmp_path, "download_split")
    assert result.returncode == 0, result.stderr
    test = (tmp_path / "data" / "splits" / "test.txt").read_text().split()
    assert len(test) == 3 and all(t.startswith("tiny_canyon/") for t in test)
    assert len((tmp_path / "data" / "splits" / "train.txt").read_text().split()) == 10 + 5


def _quaternion(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return (*(axis * np.sin(angle / 2)), np.cos(angle / 2))


def test_poses_in_tum_format_match_the_3x4_format(tmp_path):
    # A rotation of 90 degrees about z and a translation, written by hand both ways.
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([1.0, 2.0, 3.0])
    matrix = tmp_path / "poses_3x4.txt"
    matrix.write_text("# comment\nf0 " + " ".join(f"{v}" for v in np.hstack([R, t[:, None]]).ravel()) + "\n")
    tum = tmp_path / "poses_tum.txt"
    qx, qy, qz, qw = _quaternion([0, 0, 1], np.pi / 2)
    tum.write_text(f"# timestamp tx ty tz qx qy qz qw\n1631603208.5 1 2 3 {qx} {qy} {qz} {qw}\n")
    a = layout.read_poses(matrix)["f0"]
    b = layout.read_poses(tum)["1631603208.5"]
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(b[:3, :3], R, atol=1e-12)


@pytest.mark.parametrize("text", ["f0 1 2 3\n", "f0 a b c d e f g h i j k l\n", "f0 1 2 3 4 5 6 nan\n"])
def test_unreadable_poses_name_the_line(tmp_path, text):
    path = tmp_path / "poses.txt"
    path.write_text("# header\n" + text)
    with pytest.raises(UwdepthError, match=r"poses.txt: line 2: neither"):
        layout.read_poses(path)


def test_bad_or_foreign_poses_skip_the_diagnostic_with_a_warning(tmp_path, capsys):
    from uwdepth.data import summary

    folder = write_flsea_scene(tmp_path, "tiny_canyon", frames=4)
    scene = layout.scan_scene("tiny_canyon", folder, layout.FLSEA_CANYONS_INTRINSICS, require_depth=True)
    (folder / "poses.txt").write_text("this is not a pose file\n")
    assert summary.scene_mean_flow(scene, gap=1) is None
    assert "warning:" in capsys.readouterr().err
    (folder / "poses.txt").write_text("1631603208.5 1 2 3 0 0 0 1\n")  # TUM, but keyed by other timestamps
    assert summary.scene_mean_flow(scene, gap=1) is None
    assert "no pose for frame" in capsys.readouterr().err


def test_errors_name_the_users_file_not_the_staging_link(tmp_path):
    folder = write_flsea_scene(tmp_path / "user", "u_canyon", frames=3)
    first = sorted((folder / "imgs").iterdir())[0]
    first.write_bytes(b"")
    link = tmp_path / "data" / ".tmp-raw~abc" / "canyons" / "u_canyon"
    link.parent.mkdir(parents=True)
    link.symlink_to(folder.parent, target_is_directory=True)
    with pytest.raises(UwdepthError) as err:
        layout.read_rgb(link / "u_canyon" / "imgs" / first.name)
    assert str(err.value) == f"{first.resolve()}: image is an empty file"


@pytest.mark.parametrize("change, message", [
    ({"width": float("inf")}, "width must be a whole number of pixels"),
    ({"width": True}, "width must be a whole number of pixels"),
    ({"height": 10.5}, "height must be a whole number of pixels"),
    ({"cx": 1e9}, r"principal point \(1e\+09, 5\) lies outside the 10x10 frame"),
    ({"fx": -1}, "must be positive and finite"),
    ({"fy": float("nan")}, "must be positive and finite"),
])
def test_malformed_intrinsics_are_refused(change, message):
    good = {"width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 5, "cy": 5}
    with pytest.raises(UwdepthError, match=message):
        layout.intrinsics_from_dict({**good, **change}, "cam.yaml")


def test_folder_source_stays_inside_the_raw_folder(tmp_path):
    from uwdepth.config import FolderConfig

    frames = tmp_path / "dive"
    (frames / "sub").mkdir(parents=True)
    for k in range(3):
        cv2.imwrite(str(frames / f"f{k}.png"), np.full((32, 48, 3), 40 * k, np.uint8))
    (tmp_path / "cam.yaml").write_text("width: 48\nheight: 32\nfx: 40\nfy: 40\ncx: 24\ncy: 16\n")
    raw = tmp_path / "out" / "raw"
    raw.mkdir(parents=True)
    sources.build_folder(FolderConfig(path=str(frames / "sub" / ".."), intrinsics=str(tmp_path / "cam.yaml")),
                         raw, progress=False)
    written = [p for p in tmp_path.rglob("*.tiff")]
    assert written and all(raw in p.parents for p in written)


def test_footage_with_the_embedded_twin_pretrains_in_air_on_the_benchmarks_scenes(tmp_path):
    """data.embedded_twin beside a user's video: the benchmark's in-air frames become air-only
    scenes, in no split that rows train or are scored on, and the in-air phase trains on them."""
    from uwdepth.config import HomomorphicConfig, SyntheticConfig
    from uwdepth.data.cache import Cache, build_cache
    from uwdepth.method.train import Batcher

    video = _grey_video(tmp_path)
    raw = tmp_path / "raw"
    raw.mkdir()
    twin_cfg = SyntheticConfig(scenes=2, frames=5, width=64, height=40)
    sources.build_raw("folder", twin_cfg, FlseaConfig(), FolderConfig(path=str(video), intrinsics=str(tmp_path / "cam.yaml")),
                      raw, download_dir=tmp_path / "dl", progress=False, embedded_twin=True)
    _, scenes = layout.load_dataset(raw)
    assert [(s.name, s.air_only) for s in scenes] == [("dive", False), ("in_air_canyon_0", True), ("in_air_canyon_1", True)]
    rendered = next(iter(synthetic.render_scene(sources.synthetic_scene_specs(twin_cfg)[0]))).image_air
    assert np.array_equal(layout.read_rgb(scenes[1].frames[0].image), rendered)
    split = layout.split_scenes(scenes, test_frames=2, val_frames=0, train_only=[])
    assert all(i.startswith("dive/") for name in layout.SPLITS for i in split[name]) and len(split["air"]) == 10
    (tmp_path / "splits").mkdir()
    layout.write_splits(tmp_path / "splits", split)
    assert layout.read_splits(tmp_path / "splits") == split
    build_cache(scenes, split, tmp_path / "cache", 64, 32, homomorphic=HomomorphicConfig(variants=0), progress=False)
    cache = Cache(tmp_path / "cache")
    assert cache.has_in_air() and cache.in_air().ids == split["air"]
    batch = Batcher(cache.in_air(), {i: cache.K(i) for i in range(len(cache.scenes))}, (0, -1, 1),
                    AugmentConfig(), in_air=True).batch(0, 2, seed=0)
    assert batch["K"][0, 0, 0] == pytest.approx(cache.K(1)[0, 0])  # the benchmark's camera, not the dive's
    (tmp_path / "plain").mkdir()
    layout.write_splits(tmp_path / "plain", {k: v for k, v in split.items() if k != "air"})
    assert not (tmp_path / "plain" / "air.txt").exists()  # data without it: the split files as before


def test_an_unknown_scene_role_is_refused(tmp_path):
    layout.write_dataset_index(tmp_path, "folder", {"x": {"path": "x", "intrinsics": {}, "role": "sky"}})
    with pytest.raises(UwdepthError, match="role must be air or absent"):
        layout.load_dataset(tmp_path)
