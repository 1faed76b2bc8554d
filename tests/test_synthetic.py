import numpy as np
import pytest

from uwdepth.config import SyntheticConfig
from uwdepth.data import layout, sources, summary, synthetic


def _render(seed, frames=3):
    spec = synthetic.SceneSpec("s", seed, frames, 64, 40, "coastal", 0.25, vehicle_light=True)
    return list(synthetic.render_scene(spec))


def test_renderer_is_deterministic():
    a, b = _render(3), _render(3)
    for fa, fb in zip(a, b):
        assert np.array_equal(fa.image, fb.image) and np.array_equal(fa.depth, fb.depth)
        assert np.array_equal(fa.image_air, fb.image_air)
    assert not np.array_equal(a[0].image, _render(4)[0].image)


def test_frames_have_open_water_without_depth_and_a_drier_twin():
    for frame in _render(1):
        assert frame.image.dtype == np.uint8 and frame.image.shape == (40, 64, 3)
        assert frame.background.any() and (~frame.background).any()
        assert np.all(frame.depth[frame.background] == 0) and np.all(frame.depth[~frame.background] > 0)
        # red is attenuated under water but not in air
        hit = ~frame.background
        assert frame.image[hit, 0].mean() < 0.7 * frame.image_air[hit, 0].mean()


def test_caustics_move_between_frames():
    pts = np.random.default_rng(0).uniform(0, 5, (1000, 3))
    assert not np.allclose(synthetic.caustics_at(pts, 0.0, 1), synthetic.caustics_at(pts, 1.0, 1))


def test_benchmark_layout_and_ulap_correlation_is_realistic(tmp_path):
    cfg = SyntheticConfig(scenes=2, frames=8, width=96, height=60)
    sources.build_synthetic(cfg, tmp_path, progress=False)
    source, scenes = layout.load_dataset(tmp_path)
    assert source == "synthetic" and [s.name for s in scenes] == ["canyon_0", "canyon_1"]
    scene = scenes[0]
    assert (scene.root / "poses.txt").exists() and (scene.root / "intrinsics.yaml").exists()
    assert scene.twin_image(scene.frames[0]).exists()
    assert all(f.mask is not None and f.depth.name.endswith("_SeaErra_abs_depth.tif") for f in scene.frames)
    frames = [f for s in scenes for f in s.frames]
    r = summary.ulap_depth_correlation(frames)
    assert 0.3 <= r <= 0.7, r
    flow = summary.scene_mean_flow(scene, gap=1)
    assert 0.5 < flow < 10


def test_mean_flow_of_identical_poses_is_zero():
    K = synthetic.intrinsics_for(32, 20)
    depth = np.full((20, 32), 3.0)
    assert summary.mean_flow(depth, K, np.eye(4), np.eye(4)) == pytest.approx(0.0)
    moved = np.eye(4)
    moved[0, 3] = 0.3  # sideways by 0.3 m at 3 m depth: fx * 0.1 pixels
    assert summary.mean_flow(depth, K, np.eye(4), moved) == pytest.approx(K[0, 0] * 0.1, rel=1e-6)


def test_scenes_rendered_side_by_side_are_byte_for_byte_a_one_process_render(tmp_path):
    import hashlib

    def tree(root):
        digest = hashlib.sha256()
        for path in sorted(p for p in root.rglob("*") if p.is_file()):
            digest.update(str(path.relative_to(root)).encode() + path.read_bytes())
        return digest.hexdigest()

    cfg = SyntheticConfig(scenes=2, frames=4, width=64, height=48)
    for workers in (1, 2):
        (tmp_path / str(workers)).mkdir()
        sources.build_synthetic(cfg, tmp_path / str(workers), progress=False, workers=workers)
    assert tree(tmp_path / "1") == tree(tmp_path / "2")


def test_the_march_gives_the_plain_marchs_frames_bit_for_bit(monkeypatch):
    """Bracketing every ray first and bisecting all brackets together changes no ray's arithmetic."""
    from uwdepth.tools.bench.reference import plain_march

    spec = synthetic.SceneSpec("s", seed=5, frames=3, width=64, height=40, water="green", speed=0.25,
                               vehicle_light=True)
    fast = list(synthetic.render_scene(spec))
    monkeypatch.setattr(synthetic, "march", plain_march)
    for a, b in zip(fast, synthetic.render_scene(spec)):
        assert np.array_equal(a.image, b.image) and np.array_equal(a.image_air, b.image_air)
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.background, b.background)
