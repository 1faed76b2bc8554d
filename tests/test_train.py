import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import REPO
from uwdepth.config import AugmentConfig, CorrConfig, HomomorphicConfig, LossConfig, LvwConfig, ModelConfig
from uwdepth.data.cache import Cache
from uwdepth.errors import UwdepthError
from uwdepth.method.train import Batcher, RunConfig, train, training_losses
from uwdepth.models import checkpoint as ckpt
from uwdepth.models.build import build_networks


def _run(**kw):
    base = dict(model=ModelConfig(width=0.25, pose_width=0.25),
                loss=LossConfig(automask=True, lvw=LvwConfig(enabled=True), corr=CorrConfig(enabled=True, weight=1e-3)),
                augment=AugmentConfig(homomorphic=HomomorphicConfig(enabled=True, variants=2)),
                steps=6, batch_size=2, checkpoint_every=3, log_every=1, device="cpu")
    base.update(kw)
    return RunConfig(**base)


def _same_weights(a, b) -> bool:
    """All four published weight files hold the same tensors."""
    for name in ckpt.WEIGHT_FILES:
        x, y = (torch.load(folder / name, weights_only=True) for folder in (a, b))
        if x.keys() != y.keys() or not all(torch.equal(x[k], y[k]) for k in x if isinstance(x[k], torch.Tensor)):
            return False
    return True


def _same_optimiser(a, b) -> bool:
    x, y = (ckpt.load_state(folder / ckpt.STATE_FILE)["optimizer"]["state"] for folder in (a, b))
    return x.keys() == y.keys() and all(torch.equal(x[i][k], y[i][k]) for i in x for k in ("exp_avg", "exp_avg_sq"))


def test_resume_after_interruption_gives_the_same_weights(tiny_cache, tmp_path):
    cache = Cache(tiny_cache / "cache")
    run = _run()
    train(run, cache, tmp_path / "straight", tmp_path / "ck_straight", progress=False)

    def crash(step, metrics, net):
        if step == 4:
            raise KeyboardInterrupt  # killed after the step-3 checkpoint
    with pytest.raises(KeyboardInterrupt):
        train(run, cache, tmp_path / "resumed", tmp_path / "ck_resumed", log=crash, progress=False)
    assert ckpt.load_state(tmp_path / "ck_resumed" / ckpt.STATE_FILE)["step"] == 3
    summary = train(run, cache, tmp_path / "resumed", tmp_path / "ck_resumed", progress=False)
    assert summary["resumed_from"] == 3
    assert _same_weights(tmp_path / "straight", tmp_path / "resumed")
    assert _same_optimiser(tmp_path / "ck_straight", tmp_path / "ck_resumed")


def test_checkpoint_of_another_config_is_not_resumed(tiny_cache, tmp_path):
    cache = Cache(tiny_cache / "cache")
    train(_run(steps=3), cache, tmp_path / "a", tmp_path / "ck", progress=False)
    summary = train(_run(steps=3, lr=1e-3), cache, tmp_path / "b", tmp_path / "ck", progress=False)
    assert summary["resumed_from"] == 0


def test_non_finite_loss_stops_with_step_and_terms(tiny_cache, tmp_path):
    cache = Cache(tiny_cache / "cache")
    run = _run(steps=4, lr=1e30, checkpoint_every=1)  # diverges within a few steps
    with pytest.raises(UwdepthError, match=r"step \d+: non-finite (loss|gradients) \(reprojection="):
        train(run, cache, tmp_path / "m", tmp_path / "ck", progress=False)
    assert (tmp_path / "ck" / ckpt.STATE_FILE).exists()


def test_batch_contract_and_flip_mirrors_principal_point(tiny_cache):
    cache = Cache(tiny_cache / "cache")
    split = cache.in_air()
    assert np.array_equal(split.frames, cache.split("train").twin)
    batcher = Batcher(split, {i: cache.K(i) for i in range(len(cache.scenes))}, (0, -1, 1),
                      AugmentConfig(flip=True), in_air=True)
    b = batcher.batch(0, 4, seed=0)
    assert b["inputs"].shape == (4, 3, 3, 32, 64) and b["prior"].shape == (4, 1, 32, 64)
    cx = cache.K(0)[0, 2]
    for value in b["K"][:, 0, 2].tolist():
        assert value == pytest.approx(cx, abs=1e-4) or value == pytest.approx(63 - cx, abs=1e-4)
    again = batcher.batch(0, 4, seed=0)
    assert torch.equal(b["inputs"], again["inputs"])  # deterministic per (seed, step)


def test_paper_configuration_runs_a_step(tiny_cache):
    cache = Cache(tiny_cache / "cache")
    model = ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0)
    nets = build_networks(model)
    batcher = Batcher(cache.split("train"), {i: cache.K(i) for i in range(2)}, (0, -1, 1), AugmentConfig())
    loss = LossConfig(automask=True, lvw=LvwConfig(enabled=True), corr=CorrConfig(enabled=True))
    out = training_losses(nets.depth, nets.pose, batcher.batch(0, 1, 0), loss, model, frame_ids=(0, -1, 1))
    out["loss"].backward()
    assert torch.isfinite(out["loss"])


def test_init_from_refuses_foreign_weights(tmp_path):
    nets = build_networks(ModelConfig(width=0.25))
    ckpt.save_weights(tmp_path / "small", nets.depth, nets.pose, {"height": 32, "width": 64})
    other = build_networks(ModelConfig(width=0.5))
    with pytest.raises(UwdepthError, match="another shape than this architecture"):
        ckpt.load_weights(tmp_path / "small", other.depth, other.pose)
    hr = build_networks(ModelConfig(encoder="hrnet18", width=0.25))
    with pytest.raises(UwdepthError, match="keys do not match this architecture: .* missing"):
        ckpt.load_weights(tmp_path / "small", hr.depth, hr.pose)
    (tmp_path / "small" / "pose.pth").write_bytes(b"garbage")
    with pytest.raises(UwdepthError, match="pose.pth: not a loadable weights file"):
        ckpt.load_weights(tmp_path / "small", nets.depth, nets.pose)


def _free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_two_process_gloo_training_keeps_ranks_in_sync(tiny_cache, tmp_path):
    script = REPO / "tests" / "ddp_worker.py"
    result = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                             "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), str(script),
                             str(tiny_cache / "cache"), str(tmp_path)],
                            capture_output=True, text=True, timeout=240,
                            env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin", "TQDM_DISABLE": "1",
                                 "PYTHONPATH": str(REPO / "src")})
    assert result.returncode == 0, result.stderr[-2000:]
    assert "ranks in sync" in result.stdout


def test_colour_jitter_and_paper_homomorphic_touch_inputs_only(tiny_cache):
    cache = Cache(tiny_cache / "cache")
    hom = HomomorphicConfig(enabled=True, p=1.0, cutoff_range=[0.2, 0.2])
    batcher = Batcher(cache.split("train"), {i: cache.K(i) for i in range(2)}, (0, -1, 1),
                      AugmentConfig(flip=False, color_jitter=False, homomorphic=hom))
    b = batcher.batch(3, 2, seed=0)
    assert not torch.equal(b["inputs"], b["targets"])
    # one cutoff per sample for all its frames: each input frame is its own target filtered at F0 = 0.2
    from uwdepth.data.augment import homomorphic_filter
    target = (b["targets"][0, 1].permute(1, 2, 0).numpy() * 255).round().astype("uint8")
    expected = homomorphic_filter(target, 0.2)
    assert (abs(b["inputs"][0, 1].permute(1, 2, 0).numpy() * 255 - expected) <= 0.5).all()
    jitter = Batcher(cache.split("train"), {i: cache.K(i) for i in range(2)}, (0, -1, 1),
                     AugmentConfig(flip=False, color_jitter=True))
    found = [not torch.equal(jb["inputs"], jb["targets"]) for jb in (jitter.batch(s, 4, 0) for s in range(4))]
    assert any(found)  # p = 0.5 per sample


def test_checkpoint_from_another_start_is_not_resumed(tiny_cache, tmp_path):
    cache = Cache(tiny_cache / "cache")
    train(_run(steps=2), cache, tmp_path / "random", tmp_path / "ck", progress=False)
    summary = train(_run(steps=2), cache, tmp_path / "init", tmp_path / "ck", init_from=tmp_path / "random",
                    progress=False)
    assert summary["resumed_from"] == 0


def test_seeds_side_by_side_equal_seeds_one_after_another(tiny_cache, tmp_path):
    from uwdepth.method.runs import plan_workers, train_ablation

    cache = Cache(tiny_cache / "cache")
    runs = [_run(steps=2, seed=s, loss=LossConfig(automask=True)) for s in (0, 1)]
    torch.set_num_threads(1)  # the workers' thread count, so that both sides sum in the same order
    try:
        # the parallel side as on a node of two GPUs: each worker is shown one (fake) device of its own
        for workers, name, gpus in ((1, "sequential", None), (2, "parallel", ["3", "5"])):
            train_ablation(name, runs, cache, tmp_path / name / "models", tmp_path / name / "ck",
                           live_dir=tmp_path / name / "live", summary_path=tmp_path / name / "summary.json",
                           starts=None, workers=workers, threads=1, gpus=gpus)
    finally:
        torch.set_num_threads(2)
    for seed in ("s0", "s1"):
        assert _same_weights(tmp_path / "sequential" / "models" / seed, tmp_path / "parallel" / "models" / seed)
    assert not _same_weights(tmp_path / "parallel" / "models" / "s0", tmp_path / "parallel" / "models" / "s1")
    ran_on = {seed: run["gpu"] for seed, run in json.loads((tmp_path / "parallel" / "summary.json").read_text())["runs"].items()}
    assert sorted(ran_on.values()) == ["3", "5"], ran_on  # two workers, one GPU each
    assert plan_workers(3, cores=2) == (3, 1) and plan_workers(1, cores=2) == (1, 2)
    assert plan_workers(3, cuda=True, cores=16, gpus=1) == (1, 16) and plan_workers(3, workers=2, cores=8) == (2, 4)
    # a GPU node: one run per GPU, never more runs at once than GPUs; a DDP rank trains its runs in turn
    assert plan_workers(3, cuda=True, cores=16, gpus=4) == (3, 5) and plan_workers(8, cuda=True, cores=16, gpus=4) == (4, 4)
    assert plan_workers(8, workers=2, cuda=True, cores=16, gpus=4) == (2, 8)
    assert plan_workers(8, workers=6, cuda=True, cores=16, gpus=4) == (4, 4)
    assert plan_workers(3, cores=16, ranks=4) == (1, 4)


def test_curves_are_cut_back_to_the_checkpoint_with_dvclives_line_ending(tmp_path):
    from uwdepth.method.runs import truncate_curves

    metrics = tmp_path / "plots" / "metrics"
    metrics.mkdir(parents=True)
    (metrics / "loss.tsv").write_text("timestamp\tstep\tloss\n" + "".join(f"1\t{s}\t0.{s}\n" for s in (20, 40, 60, 80)))
    images = tmp_path / "plots" / "images"
    images.mkdir()
    for s in (40, 80):
        (images / f"depth_step{s:06d}.png").write_bytes(b"png")
    truncate_curves(tmp_path, 60)
    assert (metrics / "loss.tsv").read_bytes() == b"timestamp\tstep\tloss\n1\t20\t0.20\n1\t40\t0.40\n1\t60\t0.60\n"
    assert [p.name for p in images.iterdir()] == ["depth_step000040.png"]


def test_a_seed_draws_the_same_batches_flips_and_jitter_in_every_row(tiny_cache, monkeypatch):
    """Turning the homomorphic filter on changes the network input only: batch order, flips and the
    colour jitter's draws stay those of the row it is compared with."""
    from uwdepth.data import augment as aug

    cache = Cache(tiny_cache / "cache")
    Ks = {i: cache.K(i) for i in range(2)}
    seeds_seen = []
    jitter = aug.color_jitter
    monkeypatch.setattr(aug, "color_jitter", lambda x, g: (seeds_seen.append(g.initial_seed()), jitter(x, g))[1])
    plain = Batcher(cache.split("train"), Ks, (0, -1, 1), AugmentConfig())
    filtered = Batcher(cache.split("train"), Ks, (0, -1, 1),
                       AugmentConfig(homomorphic=HomomorphicConfig(enabled=True, cutoff_range=[0.1, 0.5])))
    for step in range(6):
        a, b = plain.batch(step, 4, seed=3), filtered.batch(step, 4, seed=3)
        assert np.array_equal(plain.indices(step, 4, 3), filtered.indices(step, 4, 3))
        assert torch.equal(a["targets"], b["targets"]) and torch.equal(a["K"], b["K"])  # same frames, same flips
        assert not torch.equal(a["inputs"], b["inputs"])
    assert seeds_seen[0::2] == seeds_seen[1::2]  # the same jitter draws


def test_training_keeps_freed_memory_where_the_c_library_allows(monkeypatch, tmp_path):
    import ctypes
    import platform

    from uwdepth import memory
    from uwdepth.method import loop

    memory.keep_freed_memory.cache_clear()
    assert memory.keep_freed_memory() is (platform.libc_ver()[0] == "glibc")

    def no_library(*args, **kwargs):
        raise OSError("no C library")

    memory.keep_freed_memory.cache_clear()
    with monkeypatch.context() as patch:
        patch.setattr(ctypes, "CDLL", no_library)
        assert memory.keep_freed_memory() is False  # e.g. macOS or musl: their defaults stay
    memory.keep_freed_memory.cache_clear()
    with monkeypatch.context() as patch:
        patch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
        assert memory.keep_freed_memory() is False  # the user's own settings win
    memory.keep_freed_memory.cache_clear()

    calls = []
    monkeypatch.setattr(loop, "keep_freed_memory", lambda: calls.append(1) or True)
    loop.resumable_loop(lambda step: {"loss": 0.0}, loop.Schedule(steps=2, checkpoint_every=2, log_every=1, frames=1),
                        loop.Checkpoint(tmp_path / "state.pt", "fingerprint"), snapshot=dict,
                        restore=lambda state: None, progress=False)
    assert calls == [1]  # the training loop sets it, once


def test_each_seed_trains_from_its_own_start(tiny_cache, tmp_path, monkeypatch):
    """pretrain trains one start per seed of pretrain.seeds, each with that seed; train@<row> seed s
    starts from start s and names it, with its weights' hash, in the row's summary."""
    import runpy

    import yaml

    from conftest import REPO, TINY_PARAMS, merge

    params = merge(merge(yaml.safe_load((REPO / "params.yaml").read_text()), TINY_PARAMS),
                   {"train": {"seeds": [0, 1], "validate": False, "workers": 1},
                    "pretrain": {"seeds": [0, 1], "underwater_steps": 0}, "ablations": {"baseline": {}}})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "cache").symlink_to(tiny_cache / "cache")
    monkeypatch.chdir(tmp_path)
    for stage, argv in (("pretrain", []), ("train", ["--ablation", "baseline"])):
        monkeypatch.setattr("sys.argv", [stage, *argv])
        with pytest.raises(SystemExit) as done:
            runpy.run_path(str(REPO / "stages" / f"{stage}.py"), run_name="__main__")
        assert done.value.code in (0, None)
    starts = tmp_path / "data" / "models" / "pretrain"
    assert json.loads((starts / "INFO.json").read_text())["seeds"] == [0, 1]
    assert not _same_weights(starts / "s0", starts / "s1")  # two starts, not one copied
    summary = json.loads((tmp_path / "reports" / "train" / "baseline.json").read_text())
    assert [summary["start"][s]["folder"] for s in ("s0", "s1")] == [str(Path("data/models/pretrain") / s)
                                                                     for s in ("s0", "s1")]
    assert summary["start"]["s0"]["sha256"] != summary["start"]["s1"]["sha256"]
