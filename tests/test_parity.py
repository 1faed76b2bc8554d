"""Quality parity with Monodepth2's own step: both sides start from the same weights, read the same
batches, and are scored alike."""

import importlib.util

import numpy as np
import pytest
import torch

if importlib.util.find_spec("trainer") is None:  # imported only over the stand-ins (tools/bench/monodepth2.py)
    pytest.skip("the monodepth2 package (test extra) is not installed", allow_module_level=True)

from uwdepth.data.cache import Cache  # noqa: E402
from uwdepth.method.train import Batcher, training_losses  # noqa: E402
from uwdepth.models import checkpoint as ckpt  # noqa: E402
from uwdepth.models.build import build_networks  # noqa: E402
from uwdepth.tools import parity  # noqa: E402
from uwdepth.tools.bench.monodepth2 import monodepth2_imports  # noqa: E402


@pytest.fixture(scope="module")
def parity_data(tiny_cache, tmp_path_factory):
    """The tiny benchmark cached at 96x64: Monodepth2's decoder pads its 1/32 map, which needs 2x3."""
    from uwdepth.config import HomomorphicConfig
    from uwdepth.data import cache, layout

    data = tmp_path_factory.mktemp("parity_data")
    (data / "raw").symlink_to(tiny_cache / "raw")
    _, scenes = layout.load_dataset(data / "raw")
    split = layout.split_scenes(scenes, test_frames=2, val_frames=1, train_only=[])
    cache.build_cache(scenes, split, data / "cache", 96, 64, homomorphic=HomomorphicConfig(variants=1), progress=False)
    (data / "splits").mkdir()
    (data / "splits" / "train.txt").write_text("\n".join(Cache(data / "cache").split("train").ids) + "\n")
    return data


def test_both_sides_start_alike_and_compute_the_same_loss_on_the_same_batch(parity_data, tmp_path):
    cache = Cache(parity_data / "cache")
    run = parity.baseline_run(seed=0, steps=1, batch_size=2, lr=1e-4)
    init = parity.initial_weights(run, cache, tmp_path / "init")
    nets = build_networks(run.model)
    ckpt.load_weights(init, nets.depth, nets.pose)
    batcher = Batcher(cache.split("train"), {i: cache.K(i) for i in range(len(cache.scenes))}, run.frame_ids,
                      run.augment)
    batch = batcher.batch(0, 2, 0)
    with monodepth2_imports() as trainer_module:
        t = parity.monodepth2_trainer(trainer_module, run, cache.height, cache.width, init)
        for m in [*t.models.values(), nets.depth, nets.pose]:
            m.eval()  # batch-norm running statistics aside, the two losses are one computation

        def theirs(align_corners: bool | None) -> float:
            sample = torch.nn.functional.grid_sample
            cuda = torch.Tensor.cuda
            torch.Tensor.cuda = lambda self, *a, **k: self
            if align_corners is not None:
                trainer_module.F.grid_sample = lambda *a, **k: sample(*a, **{**k, "align_corners": align_corners})
            try:
                with torch.no_grad():
                    return float(t.process_batch(parity.monodepth2_inputs(batch, run.frame_ids))[1]["loss"])
            finally:
                torch.Tensor.cuda = cuda
                trainer_module.F.grid_sample = sample

        with torch.no_grad():
            ours = float(training_losses(nets.depth, nets.pose, batch, run.loss, run.model, frame_ids=run.frame_ids,
                                         noise_generator=torch.Generator().manual_seed(0))["loss"])
        # Monodepth2 normalises pixel coordinates by (W - 1) for align_corners=True sampling, but under
        # torch >= 1.3 grid_sample defaults to False: its warp is off by up to half a pixel. With that
        # one setting as Monodepth2 meant it, the two losses are the same number.
        assert ours == pytest.approx(theirs(align_corners=True), rel=1e-5)
        assert ours != pytest.approx(theirs(align_corners=None), rel=1e-4)  # parity trains Monodepth2 as it is


def test_parity_writes_both_sides_and_an_interval(parity_data, tmp_path):
    result = parity.parity([0, 1], steps=1, batch_size=2, lr=1e-4, work=tmp_path / "work", data=parity_data)
    assert set(result["seeds"]) == {"s0", "s1"}
    for sides in result["seeds"].values():
        assert {"monodepth2", "uwdepth"} == set(sides) and all(np.isfinite(s["abs_rel"]) for s in sides.values())
    diff = result["difference_uwdepth_minus_monodepth2"]["abs_rel"]
    assert abs(diff["mean"]) < 0.05 and diff["ci_low"] is not None  # one step from one start: nearly the same model
    again = parity.parity([0], steps=1, batch_size=2, lr=1e-4, work=tmp_path / "work", data=parity_data)
    assert again["seeds"]["s0"]["uwdepth"]["frames_per_s"] > 0  # a second run trains anew, not resumes
    assert "| s1 | monodepth2 |" in parity.markdown(result, "a CPU")


def test_the_two_steps_agree_step_by_step_from_the_same_weights(parity_data, tmp_path):
    """Lockstep: at step 0 the two losses and gradient norms are one computation (float32 rounding);
    with Monodepth2's rotation given a unit axis they are one computation in float64 too; the report
    names the step where they part, or says they did not, both as Monodepth2 is and with the unit axis."""
    result = parity.run_lockstep(0, steps=3, batch_size=2, lr=1e-4, work=tmp_path, data=parity_data)
    summary, rows = result["summary"], result["rows"]
    assert summary["agree_at_start"], summary
    assert [r["step"] for r in rows] == [0, 1, 2] and all(r["loss_rel_diff"] < parity.PARTED for r in rows)
    text = parity.lockstep_markdown(result, "a CPU")
    assert summary["first_step_float64_unit_axis"]["grad_norm_rel_diff"] < 1e-9, summary
    assert [r["step"] for r in result["unit_axis"]["rows"]] == [0, 1, 2]
    float64 = result["unit_axis"]["float64_rows"]
    assert len(float64) == 3 and max(max(r["loss_rel_diff"], r["grad_norm_rel_diff"]) for r in float64) < 1e-9
    assert "They agree at step 0" in text and "stay within" in text and text.count("\n| ") == 2 * 4
    assert "In float64 they agree step by step" in text
